"""The ``mbmarl`` command: a thin face over the library API.

Numbers go to stdout (one JSON object with ``--json``); progress and logs go to stderr.
Any :class:`MbmarlError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from mbmarl.errors import MbmarlError


def _emit(args, payload: dict, human) -> None:
    if getattr(args, "json", False):
        print(json.dumps(payload, default=float))
    else:
        human(payload)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _table(title: str, rows: list[tuple[str, object]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in rows:
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console().print(table)


# ---- field -----------------------------------------------------------------------------------


def _dataclass_args(p: argparse.ArgumentParser, cls, title: str, skip=()) -> None:
    """One option per field of a config dataclass, defaults from the dataclass."""
    import typing

    g = p.add_argument_group(title)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or dataclasses.is_dataclass(hints[f.name]):
            continue
        default = f.default
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            g.add_argument(flag, action=argparse.BooleanOptionalAction, default=default)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else float
            nargs = "+" if kind is int else len(default)
            g.add_argument(flag, type=kind, nargs=nargs, default=default, metavar="V")
        elif default is None:
            g.add_argument(flag, type=int, default=None)
        else:
            g.add_argument(flag, type=type(default), default=default)


def _dataclass_from_args(cls, args, **extra):
    kw = {}
    for f in dataclasses.fields(cls):
        if hasattr(args, f.name) and f.name not in extra:
            v = getattr(args, f.name)
            kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw, **extra)


def cmd_field_generate(args) -> int:
    from mbmarl.fields import save_field
    from mbmarl.fields.stats import field_stats
    from mbmarl.fields.synth import PlumeConfig, generate_plume

    t0 = time.perf_counter()
    _log("simulating puffs ...")
    fld = generate_plume(_dataclass_from_args(PlumeConfig, args))
    _log(f"generated {fld.n} points in {time.perf_counter() - t0:.1f} s")
    save_field(fld, args.out)
    stats = field_stats(fld)
    stats.pop("local_maxima_points")
    stats["out"] = str(args.out)
    _emit(args, stats, lambda s: _table(f"field written to {args.out}", list(s.items())))
    return 0


def _stats_for(args):
    from mbmarl.fields import resolve_field
    from mbmarl.fields.stats import field_stats

    fld = resolve_field(args.field)
    return fld, field_stats(fld)


def cmd_field_stats(args) -> int:
    _, stats = _stats_for(args)
    if not args.all_maxima:
        stats.pop("local_maxima_points")
    _emit(
        args,
        stats,
        lambda s: _table(
            "field statistics", [(k, v) for k, v in s.items() if k != "local_maxima_points"]
        ),
    )
    return 0


def cmd_field_plot(args) -> int:
    import numpy as np

    from mbmarl.fields.stats import local_maxima
    from mbmarl.plots import plot_field

    fld, stats = _stats_for(args)
    maxima = local_maxima(fld)
    maxima = maxima[np.linalg.norm(fld.points[maxima] - fld.source, axis=1) > 2 * fld.spacing]
    plot_field(fld, args.out, maxima=maxima, n_slices=args.slices)
    _log(f"wrote {args.out}")
    return 0


# ---- baselines -------------------------------------------------------------------------------


def _spec_from_args(args, agents: int) -> dict:
    from mbmarl.envs.registry import env_spec

    return env_spec(
        args.env, args.field, agents, args.max_steps, args.step_size, args.detection_range
    )


def _make_env(args, num_agents=1):
    from mbmarl.envs.registry import make_env

    return make_env(_spec_from_args(args, num_agents))


def baseline(args, searcher: str):
    """Run a model-based searcher; returns (summary dict, env, result)."""
    import jax

    from mbmarl.algos.gradient import SEARCHERS
    from mbmarl.rollout import run_trials, summarize

    if args.trials < 1:
        raise MbmarlError(f"--trials must be >= 1, got {args.trials}")
    if args.env == "grid":
        raise MbmarlError(
            "the model-based searchers need a concentration reading: use --env "
            "plume or two-region-*"
        )
    env = _make_env(args)
    params = env.default_params()
    ctl = SEARCHERS[searcher](env.num_actions)
    t0 = time.perf_counter()
    res = run_trials(
        env,
        params,
        ctl,
        jax.random.PRNGKey(args.seed),
        args.trials,
        env.max_steps,
        bool(getattr(args, "plot", None)),
    )
    summary = summarize(res)
    _log(f"{args.trials} trials of {searcher} in {time.perf_counter() - t0:.1f} s")
    return summary, env, res


def cmd_baseline(args) -> int:
    import numpy as np

    summary, env, res = baseline(args, args.searcher)
    if args.plot:
        from mbmarl.plots import plot_trajectories

        traj = np.asarray(res.trajectory)[:, :, 0, :3] + env.field.lower
        ok = np.asarray(res.success)[:, 0]
        steps = np.asarray(res.steps)[:, 0]
        plot_trajectories(
            env.field,
            [(t[: s + 1], o) for t, s, o in zip(traj, steps, ok, strict=True)],
            args.plot,
            title=f"{args.searcher}: {summary['successes']}/{summary['trials']} found the source",
        )
        _log(f"wrote {args.plot}")
    _emit(args, summary, lambda s: _table(f"{args.searcher} searcher", list(s.items())))
    return 0


# ---- phase 1 and 2: collect, offline, export, behaviors -------------------------------------


def cmd_collect(args) -> int:
    from mbmarl.algos.dqn import DQNConfig, collect
    from mbmarl.data import save_dataset
    from mbmarl.envs.registry import make_env
    from mbmarl.progress import Progress

    _check_out_free(args.out)
    spec = _spec_from_args(args, args.agents)
    env = make_env(spec)
    cfg = _dataclass_from_args(DQNConfig, args)
    cfg.validate()
    with Progress(cfg.episodes, f"collect ({cfg.policy})") as bar:
        ds, _ = collect(
            env,
            cfg,
            env_spec=spec,
            progress=lambda d, t, s: bar.update(d, f"mean return {float(s['returns'].mean()):.1f}"),
        )
    save_dataset(ds, args.out)
    out = {
        "transitions": len(ds),
        "episodes": cfg.episodes,
        "mean_return": ds.meta["mean_return"],
        "out": str(args.out),
    }
    _emit(args, out, lambda s: _table(f"dataset written to {args.out}", list(s.items())))
    return 0


def _check_out_free(out) -> None:
    from pathlib import Path

    p = Path(out)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise MbmarlError(f"{out}: output exists and is not an empty folder")


def _env_from_meta(meta: dict, what: str):
    from mbmarl.envs.registry import make_env

    spec = meta.get("env_spec")
    if not spec:
        raise MbmarlError(f"{what} records no environment spec; it was not made by mbmarl collect")
    return make_env(dict(spec))


def cmd_offline(args) -> int:
    from mbmarl.algos.bcq import BCQConfig
    from mbmarl.behaviors import save_behaviors
    from mbmarl.data import load_dataset
    from mbmarl.offline import OfflineConfig, file_hash, train_offline
    from mbmarl.progress import Progress

    _check_out_free(args.out)
    ds = load_dataset(args.dataset)
    env = _env_from_meta(ds.meta, f"dataset {args.dataset}")
    cfg = _dataclass_from_args(OfflineConfig, args, bcq=_dataclass_from_args(BCQConfig, args))
    cfg.validate()
    provenance = {
        "dataset": str(args.dataset),
        "dataset_hash": file_hash(f"{args.dataset}/transitions.npz"),
        "env_spec": ds.meta.get("env_spec"),
        "collector": ds.meta.get("collector"),
    }
    with Progress(cfg.total_epochs + 2, "offline") as bar:

        def progress(stage, done, total, info):
            if stage == "bcq":
                bar.update(done, f"epoch {done}: loss {info['loss']:.3g}")
            else:
                bar.update(cfg.total_epochs + done, "behavior filter")

        bs = train_offline(ds, env, cfg, progress=progress, provenance=provenance)
    bs.info["env_spec"] = ds.meta.get("env_spec")
    save_behaviors(bs, args.out)
    i = bs.info
    out = {
        "behaviors": i["behaviors"],
        "pool": i["pool"],
        "rewards": i["rewards"],
        "klv": i["klv"],
        "kl_matrix": i["kl_matrix"],
        "mean_pairwise_kl": i["mean_pairwise_kl"],
        "bcq_return": i["bcq_return"],
        "bcq_success_rate": i["bcq_success_rate"],
        "collection_return": i["collection_return"],
        "out": str(args.out),
    }
    _emit(args, out, lambda s: _table(f"behaviors written to {args.out}", list(s.items())))
    return 0


def cmd_export_minari(args) -> int:
    from mbmarl.data import load_dataset
    from mbmarl.minari_export import export_minari

    ds = load_dataset(args.dataset)
    dataset_id = export_minari(ds, args.out, args.id)
    out = {
        "dataset_id": dataset_id,
        "root": str(args.out),
        "episodes": sum(1 for _ in ds.trajectories()),
        "transitions": len(ds),
    }
    _emit(
        args,
        out,
        lambda s: _table("Minari export (load with MINARI_DATASETS_PATH=root)", list(s.items())),
    )
    return 0


def cmd_behaviors_plot(args) -> int:
    from mbmarl.behaviors import behavior_action_distributions, load_behaviors
    from mbmarl.plots import plot_action_distributions

    if args.states < 1:
        raise MbmarlError(f"--states must be >= 1, got {args.states}")
    bs = load_behaviors(args.behaviors)
    env = _env_from_meta(bs.info, f"behavior set {args.behaviors}")
    dist = behavior_action_distributions(bs, env, args.states, args.seed)
    names = list(getattr(env, "action_names", range(env.num_actions)))
    if args.out:
        plot_action_distributions(
            dist, names, args.out, title=f"{bs.n} behaviors over {args.states} sampled states"
        )
        _log(f"wrote {args.out}")
    out = {"states": args.states, "actions": names, "distributions": dist.tolist()}
    _emit(
        args,
        out,
        lambda s: _table(
            "action distribution per behavior",
            [
                (
                    f"behavior {i + 1}",
                    " ".join(f"{n}:{p:.2f}" for n, p in zip(names, d, strict=True)),
                )
                for i, d in enumerate(s["distributions"])
            ],
        ),
    )
    return 0


# ---- bench -----------------------------------------------------------------------------------


def cmd_bench_env(args) -> int:
    from mbmarl.bench import bench_env

    if args.agents < 1 or args.steps < 1 or args.repeats < 1:
        raise MbmarlError("--agents, --steps and --repeats must be >= 1")
    out = bench_env(args.agents, args.steps, args.repeats, args.field)
    _emit(args, out, lambda s: _table("plume env step throughput", list(s.items())))
    return 0


def cmd_bench_bcq(args) -> int:
    from mbmarl.bench_bcq import bench_bcq

    rows = bench_bcq(
        tuple(args.batch_sizes),
        args.updates,
        args.transitions,
        args.seed,
        args.eval_episodes,
        progress=_log,
    )
    if args.json:
        print(json.dumps(rows, default=float))
    else:
        for row in rows:
            _table(f"BCQ, batch {row['batch_size']}: ours vs d3rlpy", list(row.items()))
    return 0


# ---- run -------------------------------------------------------------------------------------


RUN_FLAGS = {  # flag -> dotted config key
    "name": "name",
    "seeds": "seeds",
    "seed": "seed",
    "agents": "agents",
    "env": "env",
    "field": "field",
    "max_steps": "max_steps",
    "online_episodes": "online_episodes",
    "eval_trials": "eval_trials",
    "comm_loss": "selector.comm_loss",
    "switch_interval": "selector.switch_interval",
    "behaviors": "offline.behaviors",
    "collect_episodes": "collect.episodes",
}


def resolve_run_config(args):
    from mbmarl import config as C
    from mbmarl.pipeline import RunConfig

    data = C.load_config_file(args.config) if args.config else {}
    for flag, key in RUN_FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            C.merge(data, key.split("."), value)
    for text in args.set or []:
        C.merge(data, *C.parse_override(text))
    cfg = C.build(RunConfig, data)
    cfg.validate()
    return cfg


def _fmt(cell) -> str:
    if not cell or cell.get("mean") is None:
        return "-"
    if cell.get("ci95") is None:
        return f"{cell['mean']:.3g}"
    return f"{cell['mean']:.3g} ± {cell['ci95']:.2g}"


def results_table(summary: dict, title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("algorithm", "final avg reward", "success rate", "mean steps to source"):
        table.add_column(col, justify="left" if col == "algorithm" else "right")
    for algo, row in summary["algorithms"].items():
        table.add_row(
            algo,
            _fmt(row.get("final_avg_reward")),
            _fmt(row.get("success_rate")),
            _fmt(row.get("mean_steps")),
        )
    Console().print(table)


def cmd_run(args) -> int:
    """The main job: collect -> offline -> online for MBMARL and the baselines, evaluation."""
    from mbmarl.pipeline import run

    cfg = resolve_run_config(args)
    t0 = time.perf_counter()
    summary = run(
        cfg,
        args.runs_dir,
        args.overwrite,
        log=lambda msg: _log(f"[{time.perf_counter() - t0:6.1f} s] {msg}"),
    )

    def human(s):
        results_table(
            s,
            f"{cfg.agents} agents, p = {cfg.selector.comm_loss}, interval "
            f"{cfg.selector.switch_interval}, {cfg.offline.behaviors} behaviors, "
            f"{cfg.seeds} seeds (mean ± 95 % CI; success over {cfg.eval_trials} "
            "greedy episodes per seed)",
        )
        print(f"run folder: {s['run_dir']} ({s['seconds']:.0f} s)")

    _emit(args, summary, human)
    return 0


def cmd_evaluate(args) -> int:
    from pathlib import Path

    import numpy as np

    from mbmarl import config as C
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline import RunConfig, evaluate_controllers, load_controllers

    folder = Path(args.run)
    if not (folder / "config.json").is_file():
        raise MbmarlError(f"{folder}: not a run folder (no config.json)")
    if args.trials < 1:
        raise MbmarlError(f"--trials must be >= 1, got {args.trials}")
    saved = json.loads((folder / "config.json").read_text())
    cfg = C.build(RunConfig, saved["run"])
    env = make_env(saved["env_spec"])
    if env.obs_dim == 4 and "gradient" not in cfg.algorithms:  # always shown beside the others
        cfg = dataclasses.replace(cfg, algorithms=(*cfg.algorithms, "gradient"))
    ctls = load_controllers(folder, cfg, env)
    ev = evaluate_controllers(env, env.default_params(), ctls, cfg.seed_list, args.trials, _log)
    out = {}
    for algo, rows in ev.items():
        k = sum(r["successes"] for r in rows)
        steps = [r["mean_steps"] * r["successes"] for r in rows if r["successes"]]
        out[algo] = {
            "trials": args.trials * len(rows),
            "successes": k,
            "success_rate": k / (args.trials * len(rows)),
            "mean_steps": float(np.sum(steps) / k) if k else None,
            "per_seed": rows,
        }
    _emit(
        args,
        out,
        lambda s: _table(
            f"greedy evaluation of {folder}",
            [
                (
                    a,
                    f"{v['successes']}/{v['trials']} found, mean steps "
                    f"{'-' if v['mean_steps'] is None else round(v['mean_steps'], 1)}",
                )
                for a, v in s.items()
            ],
        ),
    )
    return 0


def cmd_bench_online(args) -> int:
    from mbmarl.bench import bench_online

    out = bench_online(args.agents, args.episodes, args.field)
    _emit(args, out, lambda s: _table("online phase throughput", list(s.items())))
    return 0


# ---- parser ----------------------------------------------------------------------------------


def _env_args(p):
    from mbmarl.envs.registry import ENV_NAMES

    p.add_argument("--env", default="plume", choices=ENV_NAMES)
    p.add_argument("--field", help="field file (.csv, .npz, .nc); default: built-in plume")
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--step-size", type=float, default=None, help="default: field spacing")
    p.add_argument("--detection-range", type=float, default=None, help="default: 2 x field spacing")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mbmarl", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    fld = sub.add_parser("field", help="generate, describe and plot fields")
    fsub = fld.add_subparsers(dest="field_command", required=True)
    gen = fsub.add_parser("generate", help="synthesize a plume field (puff model)")
    gen.add_argument("--out", required=True, help="output .npz")
    gen.add_argument("--json", action="store_true")
    from mbmarl.fields.synth import PlumeConfig

    _dataclass_args(gen, PlumeConfig, "plume knobs (defaults give the default field)")
    gen.set_defaults(func=cmd_field_generate)
    st = fsub.add_parser("stats", help="field statistics")
    st.add_argument("--field")
    st.add_argument("--all-maxima", action="store_true", help="list the local maxima too")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_field_stats)
    pl = fsub.add_parser("plot", help="horizontal slices with source and local maxima")
    pl.add_argument("--field")
    pl.add_argument("--out", required=True)
    pl.add_argument("--slices", type=int, default=4)
    pl.set_defaults(func=cmd_field_plot)

    bl = sub.add_parser("baseline", help="model-based searchers")
    bl.add_argument("searcher", choices=["gradient", "random"])
    bl.add_argument("--trials", type=int, default=100)
    bl.add_argument("--seed", type=int, default=0)
    _env_args(bl)
    bl.add_argument("--plot", help="draw trajectories over the field to this file")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(func=cmd_baseline)

    be = sub.add_parser("bench", help="benchmarks that print numbers")
    bsub = be.add_subparsers(dest="bench_command", required=True)
    benv = bsub.add_parser("env", help="plume environment agent-steps per second")
    benv.add_argument("--agents", type=int, default=4096)
    benv.add_argument("--steps", type=int, default=1000)
    benv.add_argument("--repeats", type=int, default=3)
    benv.add_argument("--field")
    benv.add_argument("--json", action="store_true")
    benv.set_defaults(func=cmd_bench_env)

    bbcq = bsub.add_parser("bcq", help="our discrete BCQ vs d3rlpy's (needs make bench-bcq)")
    bbcq.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    bbcq.add_argument("--updates", type=int, default=20000)
    bbcq.add_argument("--transitions", type=int, default=200_000)
    bbcq.add_argument("--eval-episodes", type=int, default=20)
    bbcq.add_argument("--seed", type=int, default=0)
    bbcq.add_argument("--json", action="store_true")
    bbcq.set_defaults(func=cmd_bench_bcq)

    from mbmarl.algos.bcq import BCQConfig
    from mbmarl.algos.dqn import DQNConfig
    from mbmarl.offline import OfflineConfig

    col = sub.add_parser("collect", help="phase 1: collect transitions (DQN or random)")
    _env_args(col)
    col.add_argument("--agents", type=int, default=4)
    col.add_argument("--out", required=True, help="dataset folder to create")
    col.add_argument("--json", action="store_true")
    _dataclass_args(col, DQNConfig, "collection (DQN) knobs", skip=("chunk",))
    col.set_defaults(func=cmd_collect)

    off = sub.add_parser("offline", help="phase 2: BCQ, R&ESN and the behavior filter")
    off.add_argument("--dataset", required=True)
    off.add_argument("--out", required=True, help="behavior-set folder to create")
    off.add_argument("--json", action="store_true")
    _dataclass_args(off, OfflineConfig, "R&ESN and filter knobs")
    _dataclass_args(off, BCQConfig, "BCQ knobs", skip=("seed",))
    off.set_defaults(func=cmd_offline)

    exp = sub.add_parser("export", help="export a dataset to other tools' formats")
    esub = exp.add_subparsers(dest="export_command", required=True)
    emin = esub.add_parser("minari", help="Minari (HDF5), one episode per agent-episode")
    emin.add_argument("--dataset", required=True)
    emin.add_argument("--out", required=True, help="Minari root folder")
    emin.add_argument("--id", default=None, help="dataset id (default mbmarl/<env>-<policy>-v0)")
    emin.add_argument("--json", action="store_true")
    emin.set_defaults(func=cmd_export_minari)

    beh = sub.add_parser("behaviors", help="inspect a behavior set")
    bhsub = beh.add_subparsers(dest="behaviors_command", required=True)
    bplot = bhsub.add_parser("plot", help="Fig. 4(a): action distribution of each behavior")
    bplot.add_argument("behaviors")
    bplot.add_argument("--out", help="figure file (.png, .pdf, .svg)")
    bplot.add_argument("--states", type=int, default=20000)
    bplot.add_argument("--seed", type=int, default=0)
    bplot.add_argument("--json", action="store_true")
    bplot.set_defaults(func=cmd_behaviors_plot)

    run = sub.add_parser("run", help="the main job: collect, offline, online, evaluate")
    run.add_argument("--config", help="YAML or TOML file with run options")
    run.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any option, e.g. --set selector.gamma=0.9 (repeatable)",
    )
    run.add_argument("--name", help="run folder name under --runs-dir (default: default)")
    run.add_argument("--runs-dir", default="runs")
    run.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    for flag, kind in (
        ("seeds", int),
        ("seed", int),
        ("agents", int),
        ("max_steps", int),
        ("online_episodes", int),
        ("eval_trials", int),
        ("comm_loss", float),
        ("switch_interval", int),
        ("behaviors", int),
        ("collect_episodes", int),
    ):
        run.add_argument("--" + flag.replace("_", "-"), type=kind, default=None)
    from mbmarl.envs.registry import ENV_NAMES

    run.add_argument("--env", choices=ENV_NAMES, default=None)
    run.add_argument("--field", default=None)
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=cmd_run)

    ev = sub.add_parser("evaluate", help="greedy evaluation of a run folder's trained agents")
    ev.add_argument("run")
    ev.add_argument("--trials", type=int, default=100)
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(func=cmd_evaluate)

    bonl = bsub.add_parser("online", help="selector training agent-steps per second")
    bonl.add_argument("--agents", type=int, default=4)
    bonl.add_argument("--episodes", type=int, default=2)
    bonl.add_argument("--field")
    bonl.add_argument("--json", action="store_true")
    bonl.set_defaults(func=cmd_bench_online)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MbmarlError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mbmarl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
