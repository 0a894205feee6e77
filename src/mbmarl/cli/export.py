"""``mbmarl export``: a data set as Minari (``export minari``), a trained run's controller as a
bundle for a robot (``export onnx``), a model-based searcher as a bundle for a world
(``export searcher``)."""

from __future__ import annotations

from pathlib import Path

from mbmarl.cli.common import JSON_HELP, emit, table
from mbmarl.support.errors import InputError


def _export_which(run, asked: str | None):
    """The algorithm to export (its registry record): the one asked for, else MBMARL where the
    run trained it, else the run's one algorithm with a bundle. Each record says which bundle
    it exports to, or why it has none (``Algorithm.bundle`` / ``no_bundle``)."""
    from mbmarl.algos import registry
    from mbmarl.pipeline.folder import RunFolder

    cfg, _ = RunFolder(run).read_config()
    trained = [a.name for a in cfg.chosen()]
    ready = [n for n in trained if registry.get(n).bundle]
    if asked is not None:
        if asked not in trained:
            raise InputError(f"{run}: the run did not train {asked!r} (it trained "
                              f"{', '.join(trained)}; exportable: {', '.join(ready) or 'none'})")
        algo = registry.get(asked)
        if algo.bundle is None:
            raise InputError(f"{run}: {asked} cannot be exported: {algo.no_bundle}")
        return algo
    if registry.MBMARL in ready:
        return registry.get(registry.MBMARL)
    if len(ready) == 1:
        return registry.get(ready[0])
    why = "; ".join(f"{n}: {registry.get(n).no_bundle}" for n in trained if n not in ready)
    raise InputError(f"{run}: name one with --algorithm (exportable of this run: "
                      f"{', '.join(ready)})" if ready else
                      f"{run}: nothing this run trained can be exported ({why})")


def cmd_export_onnx(args) -> int:
    if not Path(args.run).is_dir():
        raise InputError(f"{args.run}: no such run folder")
    algo = _export_which(args.run, args.algorithm)
    which = algo.name
    if algo.bundle == "actor":
        from mbmarl.deploy.actor_export import export_run_actor

        return _said_bundle(args, export_run_actor(args.run, args.out, which, args.seed,
                                                    args.overwrite))
    if algo.bundle == "planner":
        from mbmarl.deploy.planner_export import export_run_planner

        return _said_bundle(args, export_run_planner(args.run, args.out, which,
                                                      args.overwrite))
    if algo.bundle == "policy":
        from mbmarl.deploy.policy_export import export_policy_bundle

        meta = export_policy_bundle(args.run, args.out, which, args.seed, args.overwrite)
        out = {"bundle": str(args.out), "hash": meta["hash"], "algorithm": which,
               "source_run": meta["source_run"], "seed": meta["source_seed"],
               "agents": meta["num_agents"], "features": meta["feature_dim"],
               "files": sorted(meta["files"])}
        emit(args, out, lambda s: table("ONNX bundle", [(k, v) for k, v in s.items()
                                                         if k != "files"]))
        return 0
    from mbmarl.deploy.bundle import export_bundle

    meta = export_bundle(args.run, args.out, args.seed, overwrite=args.overwrite)
    out = {
        "bundle": str(args.out),
        "hash": meta["hash"],
        "source_run": meta["source_run"],
        "seed": meta["source_seed"],
        "agents": meta["num_agents"],
        "behaviors": meta["num_behaviors"],
        "switch_interval": meta["switch_interval"],
        "files": sorted(meta["files"]),
    }
    emit(args, out, lambda s: table("ONNX bundle", [(k, v) for k, v in s.items()
                                                     if k != "files"]))
    return 0


def _said_bundle(args, meta: dict) -> int:
    out = {"bundle": str(args.out), "hash": meta["hash"], "algorithm": meta["algorithm"],
           "agents": meta["num_agents"], "comm_loss": meta["trained_comm_loss"],
           "files": sorted(meta["files"])}
    emit(args, out, lambda s: table(f"{meta['algorithm']} bundle",
                                    [(k, v) for k, v in s.items() if k != "files"]))
    return 0


def cmd_export_searcher(args) -> int:
    """A model-based searcher as a bundle for the world the flags give (nothing to train)."""
    from mbmarl.algos import registry
    from mbmarl.cli.common import env_from_args
    from mbmarl.core.comm import check_loss
    from mbmarl.deploy.planner_export import export_planner_bundle
    from mbmarl.pipeline.searchers import searcher_section

    algo = registry.get(args.searcher)
    if algo.bundle != "planner":
        raise InputError(f"{args.searcher} cannot be exported on its own: {algo.no_bundle}")
    check_loss(args.comm_loss)
    section = searcher_section(algo, args.set or ())
    env = env_from_args(args)
    missing = algo.missing(env.spec.capabilities)
    if missing:
        where = ("source-tracking, -1d or -3d" if "hits" in missing
                 else "plume or two-region-*")
        raise InputError(f"{algo.name} needs {', '.join(missing)}, which --env {env.name} "
                          f"lacks (use --env {where})")
    meta = export_planner_bundle(args.searcher, env, env.spec, section, args.out,
                                 args.comm_loss, {"source": "mbmarl export searcher"},
                                 args.overwrite)
    return _said_bundle(args, meta)


def cmd_export_minari(args) -> int:
    from mbmarl.adapters.minari import export_minari
    from mbmarl.artifacts.data import load_dataset

    ds = load_dataset(args.dataset)
    dataset_id = export_minari(ds, args.out, args.id, overwrite=args.overwrite)
    out = {
        "dataset_id": dataset_id,
        "root": str(args.out),
        "episodes": sum(1 for _ in ds.trajectories()),
        "transitions": len(ds),
    }
    title = "Minari export (load with MINARI_DATASETS_PATH=root)"
    emit(args, out, lambda s: table(title, list(s.items())))
    return 0


def add_parsers(sub) -> None:
    exp = sub.add_parser("export", help="export a data set (minari), a trained run (onnx) or a "
                         "searcher (searcher)")
    esub = exp.add_subparsers(dest="export_command", required=True)
    emin = esub.add_parser("minari", help="Minari (HDF5), one episode per agent-episode")
    emin.add_argument("--dataset", required=True, help="data set folder (mbmarl collect --out)")
    emin.add_argument("--out", required=True, help="Minari root folder")
    emin.add_argument("--id", default=None, help="dataset id (default mbmarl/<env>-<policy>-v0)")
    emin.add_argument("--overwrite", action="store_true",
                      help="replace an earlier mbmarl export of the same id")
    emin.add_argument("--json", action="store_true", help=JSON_HELP)
    emin.set_defaults(func=cmd_export_minari)

    p = esub.add_parser("onnx", help="a trained run as ONNX models + a numpy-runtime bundle")
    p.add_argument("run", help="run folder (runs/<name>)")
    p.add_argument("--out", required=True, help="bundle folder to create")
    p.add_argument("--seed", type=int, default=None, help="which seed's policies (first)")
    p.add_argument("--algorithm", default=None,
                   help="mbmarl (its behaviors and selectors), or a policy bundle of "
                        "recurrent, belief-input, maac, reinforce, bcq, infotaxis, gradient, "
                        "tracking-infotaxis or belief-value; "
                        "default: mbmarl where the run trained it")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a bundle of ours at --out (never another folder)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_export_onnx)

    from mbmarl.cli.common import env_args
    from mbmarl.core.comm_config import MESSAGE_LOSS
    from mbmarl.support.names import PLANNERS

    p = esub.add_parser("searcher", help="a model-based searcher as a bundle for a world "
                        "(nothing to train: its map, its moves and its options)")
    p.add_argument("searcher", choices=PLANNERS, help="the searcher")
    env_args(p, agents=1)
    p.add_argument("--comm-loss", type=float, default=MESSAGE_LOSS,
                   help=f"the link's message loss it is meant for (default {MESSAGE_LOSS}; "
                        "deploy simulate flies at it unless told otherwise)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="an option of the searcher's section, e.g. threshold=0.5")
    p.add_argument("--out", required=True, help="bundle folder to create")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a bundle of ours at --out (never another folder)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_export_searcher)
