"""Phases 1 and 2 on their own: ``mbmarl collect``, ``offline``, ``behaviors plot``."""

from __future__ import annotations

from mbmarl.cli.common import (
    JSON_HELP,
    check_out_free,
    dataclass_args,
    dataclass_from_args,
    emit,
    env_args,
    env_from_args,
    env_from_meta,
    log,
    table,
)
from mbmarl.settings.limits import check_memory, rows_bytes
from mbmarl.support.errors import InputError


def cmd_collect(args) -> int:
    from mbmarl.algos.dqn import DQNConfig, collect
    from mbmarl.artifacts.data import save_dataset
    from mbmarl.support.progress import Progress

    check_out_free(args.out)
    env = env_from_args(args)
    cfg = dataclass_from_args(DQNConfig, args)
    cfg.validate()
    steps, n = env.max_steps, env.num_agents
    dims = {"obs_dim": env.obs_dim, "num_actions": env.num_actions, "agents": n}
    check_memory(
        rows_bytes(cfg.episodes, steps, n, env.obs_dim) + cfg.memory_bytes(**dims),
        f"collecting {cfg.episodes} episodes (with the DQN's network and buffer)",
    )
    with Progress(cfg.episodes, f"collect ({cfg.policy})") as bar:
        ds, _ = collect(
            env,
            cfg,
            seed=args.seed,
            progress=lambda d, t, s: bar.update(d, f"mean return {float(s['returns'].mean()):.1f}"),
        )
    save_dataset(ds, args.out)
    out = {
        "transitions": len(ds),
        "episodes": cfg.episodes,
        "mean_return": ds.meta["mean_return"],
        "out": str(args.out),
    }
    emit(args, out, lambda s: table(f"dataset written to {args.out}", list(s.items())))
    return 0


def cmd_offline(args) -> int:
    from mbmarl.algos.bcq import BCQConfig
    from mbmarl.artifacts.data import load_dataset
    from mbmarl.pipeline.behaviors import save_behaviors
    from mbmarl.pipeline.offline import OfflineConfig, dataset_provenance, train_offline
    from mbmarl.support.progress import Progress

    check_out_free(args.out)
    ds = load_dataset(args.dataset)
    env = env_from_meta(ds.meta, f"dataset {args.dataset}")
    cfg = dataclass_from_args(OfflineConfig, args, bcq=dataclass_from_args(BCQConfig, args))
    cfg.validate()
    dims = {"obs_dim": env.obs_dim, "num_actions": env.num_actions, "agents": env.num_agents}
    check_memory(cfg.memory_bytes(**dims), "the offline phase (its networks, pool and tests)")
    provenance = dataset_provenance(args.dataset, ds, env)
    with Progress(cfg.total_epochs + 2, "offline") as bar:

        def progress(stage, done, total, info):
            if stage == "train":
                bar.update(done, f"epoch {done}: loss {info['loss']:.3g}")
            else:
                bar.update(cfg.total_epochs + done, "behavior filter")

        bs = train_offline(ds, env, cfg, progress=progress, provenance=provenance, seed=args.seed)
    save_behaviors(bs, args.out)
    keys = (
        "behaviors",
        "pool",
        "rewards",
        "klv",
        "kl_matrix",
        "mean_pairwise_kl",
        "bcq_return",
        "bcq_success_rate",
        "collection_return",
    )
    out = {k: bs.info[k] for k in keys} | {"out": str(args.out)}
    emit(args, out, lambda s: table(f"behaviors written to {args.out}", list(s.items())))
    return 0


def cmd_behaviors_plot(args) -> int:
    from mbmarl.artifacts.folders import check_writable
    from mbmarl.pipeline.behaviors import behavior_action_distributions, check_fits, load_behaviors
    from mbmarl.reporting.plots import plot_action_distributions

    if args.states < 1:
        raise InputError(f"--states must be >= 1, got {args.states}")
    if args.out:
        check_writable(args.out)
    bs = load_behaviors(args.behaviors)
    env = env_from_meta(bs.info, f"behavior set {args.behaviors}")
    check_fits(bs, env, args.behaviors)
    check_memory(args.states * (env.obs_dim + bs.n) * 8, f"--states {args.states}")
    dist = behavior_action_distributions(bs, env, args.states, args.seed)
    names = list(getattr(env, "action_names", range(env.num_actions)))
    if args.out:
        title = f"{bs.n} behaviors over {args.states} sampled states"
        plot_action_distributions(dist, names, args.out, title=title)
        log(f"wrote {args.out}")
    out = {"states": args.states, "actions": names, "distributions": dist.tolist()}

    def rows(s):
        return [
            (f"behavior {i + 1}", " ".join(f"{n}:{p:.2f}" for n, p in zip(names, d, strict=True)))
            for i, d in enumerate(s["distributions"])
        ]

    emit(args, out, lambda s: table("action distribution per behavior", rows(s)))
    return 0


def add_parsers(sub) -> None:
    from mbmarl.algos.bcq_config import BCQConfig
    from mbmarl.algos.dqn_config import DQNConfig
    from mbmarl.pipeline.offline_config import OfflineConfig

    col = sub.add_parser("collect", help="phase 1: collect transitions (DQN or random)")
    env_args(col, agents=4)
    col.add_argument("--out", required=True, help="dataset folder to create")
    col.add_argument("--seed", type=int, default=0, help="the collection stream's seed (default 0)")
    col.add_argument("--json", action="store_true", help=JSON_HELP)
    dataclass_args(col, DQNConfig, "collection (DQN) knobs", skip=("chunk",))
    col.set_defaults(func=cmd_collect)

    off = sub.add_parser("offline", help="phase 2: BCQ, R&ESN and the behavior filter")
    off.add_argument("--dataset", required=True, help="data set folder (mbmarl collect --out)")
    off.add_argument("--out", required=True, help="behavior-set folder to create")
    off.add_argument("--seed", type=int, default=0, help="the offline stream's seed (default 0)")
    off.add_argument("--json", action="store_true", help=JSON_HELP)
    dataclass_args(off, OfflineConfig, "R&ESN and filter knobs")
    dataclass_args(off, BCQConfig, "BCQ knobs")
    off.set_defaults(func=cmd_offline)

    beh = sub.add_parser("behaviors", help="inspect a behavior set")
    bhsub = beh.add_subparsers(dest="behaviors_command", required=True)
    bplot = bhsub.add_parser("plot", help="Fig. 4(a): action distribution of each behavior")
    bplot.add_argument("behaviors")
    bplot.add_argument("--out", help="figure file (.png, .pdf, .svg)")
    bplot.add_argument("--states", type=int, default=20000,
                       help="states the action distributions are drawn on (default 20000)")
    bplot.add_argument("--seed", type=int, default=0, help="which states (default 0)")
    bplot.add_argument("--json", action="store_true", help=JSON_HELP)
    bplot.set_defaults(func=cmd_behaviors_plot)
