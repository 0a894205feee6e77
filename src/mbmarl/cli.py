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


def _plume_config_args(p: argparse.ArgumentParser) -> None:
    from mbmarl.fields.synth import PlumeConfig

    g = p.add_argument_group("plume knobs (defaults give the default field)")
    for f in dataclasses.fields(PlumeConfig):
        default = f.default
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, tuple):
            g.add_argument(flag, type=float, nargs=len(default), default=default, metavar="V")
        else:
            g.add_argument(flag, type=type(default), default=default)


def cmd_field_generate(args) -> int:
    from mbmarl.fields import save_field
    from mbmarl.fields.stats import field_stats
    from mbmarl.fields.synth import PlumeConfig, generate_plume

    kw = {f.name: getattr(args, f.name) for f in dataclasses.fields(PlumeConfig)}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
    t0 = time.perf_counter()
    _log("simulating puffs ...")
    fld = generate_plume(PlumeConfig(**kw))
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


def _make_env(args, num_agents=1):
    from mbmarl.envs import PlumeEnv, make_two_region_env
    from mbmarl.fields import resolve_field

    if args.env == "plume":
        return PlumeEnv(
            resolve_field(args.field),
            num_agents,
            max_steps=args.max_steps,
            step_size=args.step_size,
            detection_range=args.detection_range,
        )
    if args.field:
        raise MbmarlError("--field applies to --env plume only")
    return make_two_region_env(args.env.removeprefix("two-region-"), max_steps=args.max_steps)


def baseline(args, searcher: str):
    """Run a model-based searcher; returns (summary dict, env, result)."""
    import jax

    from mbmarl.algos.gradient import SEARCHERS
    from mbmarl.rollout import run_trials, summarize

    if args.trials < 1:
        raise MbmarlError(f"--trials must be >= 1, got {args.trials}")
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


# ---- bench -----------------------------------------------------------------------------------


def cmd_bench_env(args) -> int:
    from mbmarl.bench import bench_env

    if args.agents < 1 or args.steps < 1:
        raise MbmarlError("--agents and --steps must be >= 1")
    out = bench_env(args.agents, args.steps, args.repeats, args.field)
    _emit(args, out, lambda s: _table("plume env step throughput", list(s.items())))
    return 0


# ---- run -------------------------------------------------------------------------------------


def cmd_run(args) -> int:
    """The main job. Until the learning pipeline lands: gradient ascent on the default field."""
    from mbmarl.fields import resolve_field
    from mbmarl.fields.stats import field_stats

    fld = resolve_field(args.field)
    stats = field_stats(fld)
    stats.pop("local_maxima_points")
    summary, _, _ = baseline(args, "gradient")
    out = {"field": stats, "gradient": summary}
    _emit(
        args,
        out,
        lambda s: (
            _table("field", list(s["field"].items())),
            _table("gradient ascent", list(s["gradient"].items())),
        ),
    )
    return 0


# ---- parser ----------------------------------------------------------------------------------


def _env_args(p):
    p.add_argument(
        "--env", default="plume", choices=["plume", "two-region-blue", "two-region-green"]
    )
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
    _plume_config_args(gen)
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

    run = sub.add_parser("run", help="the main job on the built-in default")
    run.add_argument("--trials", type=int, default=100)
    run.add_argument("--seed", type=int, default=0)
    _env_args(run)
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=cmd_run)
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
