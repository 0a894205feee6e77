"""A bundle on a simulated robot: ``mbmarl deploy simulate``, ``bench deploy`` (``mbmarl export``
writes bundles: :mod:`mbmarl.cli.export`)."""

from __future__ import annotations

from mbmarl.cli.common import JSON_HELP, console, emit, log, table
from mbmarl.support.errors import InputError


def _positive(name, value):
    if value is not None and value < 1:
        raise InputError(f"--{name} must be >= 1, got {value}")


def cmd_simulate(args) -> int:
    from mbmarl.deploy.simulate import (
        bundle_env,
        bundle_spec,
        check_missions,
        fly,
        load_bundle,
        summary,
    )
    from mbmarl.deploy.simulate_policy import bundle_format

    _positive("missions", args.missions)
    _positive("switch-interval", args.switch_interval)
    if args.video:  # its writer and folder, before any mission
        from mbmarl.reporting.replay import check_video_path

        check_video_path(args.video)
    from mbmarl.deploy.policy_bundle import FORMAT as POLICY

    if bundle_format(args.bundle) == POLICY:
        return _simulate_policy(args)
    bundle = load_bundle(args.bundle)
    check_missions(bundle, args.missions, bundle_spec(bundle).max_steps)  # before any work
    env = bundle_env(bundle, args.field)
    p = bundle.meta["trained_comm_loss"] if args.comm_loss is None else args.comm_loss
    m = fly(bundle, env, args.missions, p, args.seed, args.backend, args.switch_interval,
            args.epsilon, record=bool(args.video))
    _write_replay(args, env, m, "mbmarl bundle")
    out = {
        **summary(m),
        "runtime": args.backend,
        "comm_loss": p,
        "switch_interval": args.switch_interval or bundle.switch_interval,
        "seconds": m.seconds,
    }
    log(f"{args.missions} missions with the {args.backend} runtime in {m.seconds:.1f} s")
    emit(args, out, lambda s: table("deploy simulate", list(s.items())))
    return 0


def _simulate_policy(args) -> int:
    from mbmarl.deploy.simulate import summary
    from mbmarl.deploy.simulate_policy import fly_policy, load_policy_bundle, policy_env

    if args.switch_interval is not None or args.epsilon:
        raise InputError("--switch-interval and --epsilon are MBMARL's; a searcher with "
                          "memory has no behaviors to switch")
    pb = load_policy_bundle(args.bundle)
    env, pb = policy_env(pb, args.field)
    p = pb.meta["trained_comm_loss"] if args.comm_loss is None else args.comm_loss
    m = fly_policy(pb, env, args.missions, p, args.seed, args.backend, record=bool(args.video),
                   progress=log)
    _write_replay(args, env, m, f"{pb.algorithm} bundle")
    out = {**summary(m), "algorithm": pb.algorithm, "runtime": args.backend, "comm_loss": p,
           "field": str(args.field) if args.field else "the bundle's own",
           "seconds": m.seconds,
           "ms_per_decision": 1e3 * m.controller_seconds / max(m.decisions, 1)}
    log(f"{args.missions} missions with the {args.backend} runtime in {m.seconds:.1f} s")
    emit(args, out, lambda s: table("deploy simulate", list(s.items())))
    return 0


def _write_replay(args, env, m, title: str) -> None:
    """``--video``: the first mission as the robots flew it (behaviors, the link, a belief)."""
    if not args.video:
        return
    from mbmarl.reporting.replay import replay_frames, write_video

    r = m.replay
    write_video(replay_frames(env, r["trajectory"], m.steps[0], m.success[0], r["views"],
                              r.get("cells"), title=title), args.video)
    log(f"wrote {args.video}")


def cmd_bench_deploy(args) -> int:
    from mbmarl.deploy.bench import bench_deploy
    from mbmarl.deploy.simulate import bundle_spec, check_missions, load_bundle

    _positive("missions", args.missions)
    _positive("switch-interval", args.switch_interval)
    _positive("timing-missions", args.timing_missions)
    from mbmarl.core.comm import check_loss

    check_loss(args.comm_loss, "--comm-loss")
    from mbmarl.deploy.policy_bundle import FORMAT as POLICY
    from mbmarl.deploy.simulate_policy import bundle_format

    if bundle_format(args.bundle) == POLICY:
        raise InputError(f"{args.bundle}: a policy bundle; bench deploy times the paper's "
                          "embedded test on an MBMARL bundle (deploy simulate reports this "
                          "bundle's time per decision)")
    bundle = load_bundle(args.bundle)
    check_missions(bundle, args.missions, bundle_spec(bundle).max_steps)  # before any work
    out = bench_deploy(bundle, args.missions, args.comm_loss, args.switch_interval, args.seed,
                       args.timing_missions, args.field, log=log)

    def human(s):
        from rich.table import Table

        t = Table(title=f"bench deploy: {s['missions']} missions, {s['agents']} agents, "
                        f"p {s['comm_loss']}, interval {s['switch_interval']} "
                        f"(paper: {s['paper']['seconds_per_mission']} s per mission on a TX2)")
        for col in ("runtime", "success", "per decision (us)", "per mission (s)"):
            t.add_column(col)
        for r in s["results"]:
            ok = f"{r['successes']}/{r['trials']}" if "successes" in r else "-"
            us = f"{r['decision_us']:.1f}" if "decision_us" in r else "-"
            t.add_row(r["runtime"], ok, us, f"{r['mission_s']:.4f}")
        console().print(t)

    emit(args, out, human)
    return 0


def _bundle_args(p, missions: int) -> None:
    p.add_argument("bundle", help="folder written by mbmarl export onnx or export searcher")
    p.add_argument("--field", help="the bundle's field file where it lies on this machine (a "
                                   "policy bundle: any plume field to fly in)")
    p.add_argument("--missions", type=int, default=missions,
                   help=f"missions to fly (default {missions})")
    p.add_argument("--seed", type=int, default=0, help="starts and link losses")
    p.add_argument("--switch-interval", type=int, default=None,
                   help="steps between selections (default: the bundle's)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)


def add_bench_parser(bsub) -> None:
    from mbmarl.deploy.embedded import EMBEDDED_TEST as paper

    p = bsub.add_parser("deploy", help="the paper's embedded test on an exported bundle")
    _bundle_args(p, missions=paper["missions"])
    p.set_defaults(switch_interval=paper["switch_interval"])
    p.add_argument("--comm-loss", type=float, default=paper["comm_loss"],
                   help=f"message loss p (default {paper['comm_loss']}, the paper's embedded "
                        "test)")
    p.add_argument("--timing-missions", type=int, default=10,
                   help="missions flown one at a time for the per-decision timing")
    p.set_defaults(func=cmd_bench_deploy)


def add_parsers(sub) -> None:
    dep = sub.add_parser("deploy", help="run an exported bundle")
    dsub = dep.add_subparsers(dest="deploy_command", required=True)
    p = dsub.add_parser("simulate", help="missions with the robot runtime against the env")
    _bundle_args(p, missions=100)
    p.add_argument("--comm-loss", type=float, default=None,
                   help="message loss p (default: the p the bundle was trained with)")
    p.add_argument("--backend", choices=["numpy", "onnxruntime"], default="numpy",
                   help="what runs the models (default numpy)")
    p.add_argument("--epsilon", type=float, default=0.0, help="selector exploration")
    p.add_argument("--video", default=None, metavar="PATH",
                   help="the first mission as an animation (.gif; .mp4 with the video extra): "
                        "paths, each agent's behavior or belief, the messages the link lost")
    p.set_defaults(func=cmd_simulate)
