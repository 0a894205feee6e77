"""``mbmarl run``, ``mbmarl evaluate`` and ``mbmarl baseline``: thin faces over
:mod:`mbmarl.pipeline` and the algorithm registry.

Their parsers import nothing heavy: the registry's module is light, but its records (the
algorithms' modules, JAX) load only when a command runs; what the parsers show of them comes
from :mod:`mbmarl.support.names` and :data:`SHORTCUTS`."""

from __future__ import annotations

import time

from mbmarl.algos import registry
from mbmarl.cli.common import JSON_HELP, console, emit, env_args, env_from_args, log, table
from mbmarl.core.comm_config import MESSAGE_LOSS
from mbmarl.settings.defaults import SWITCH_INTERVAL
from mbmarl.support.errors import InputError
from mbmarl.support.names import ENV_NAMES, SEARCHERS

RUN_FLAGS = {  # flag -> dotted config key; algorithms add their own shortcuts
    "name": "name",
    "seeds": "seeds",
    "seed": "seed",
    "agents": "agents",
    "env": "env",
    "field": "field",
    "wall": "wall",
    "split": "split",
    "max_steps": "max_steps",
    "online_episodes": "online_episodes",
    "eval_trials": "eval_trials",
    "comm_loss": "comm.loss",
    "behaviors": "offline.behaviors",
    "collect_episodes": "collect.episodes",
}

# the built-in algorithms' shortcuts (``Algorithm.shortcuts``) as the parser offers them without
# importing the algorithms: {flag: (dotted key, default)}; tests/test_cli.py pins them to the
# registry's records and their sections' defaults
SHORTCUTS = {"switch_interval": ("selector.switch_interval", SWITCH_INTERVAL)}


FLAG_HELP = {  # what each shortcut sets; --help adds the config key and its default
    "name": "the run folder's name under --runs-dir",
    "seeds": "how many seeds, trained together",
    "seed": "the first seed",
    "agents": "number of agents",
    "env": "the world",
    "field": "a field file for the plume world (.csv, .npz, .nc; none: the built-in one)",
    "wall": "the plume's rule for a move out of the box (none: the paper's, clip)",
    "split": "--env plume-family: the field family's split (none: train)",
    "max_steps": "steps per episode",
    "online_episodes": "online training episodes (the paper: 2000)",
    "eval_trials": "evaluation episodes per seed",
    "comm_loss": "message-loss probability p of the link",
    "behaviors": "number of behaviors the filter keeps",
    "collect_episodes": "episodes of the collection DQN",
    "switch_interval": "steps between the selector's picks of a behavior",
}


def default_of(key: str):
    """The built-in default of a dotted run option (``comm.loss``, ``collect.episodes``), read
    from the config classes' fields so that --help cannot drift from them (without building a
    config: that loads every algorithm's section); an algorithm's shortcut from
    :data:`SHORTCUTS`."""
    from mbmarl.pipeline.run_config import RunConfig
    from mbmarl.settings.config_files import default

    shortcut = dict(SHORTCUTS.values())
    return shortcut[key] if key in shortcut else default(RunConfig, key)


def parser_flags() -> dict:
    """What the parser offers: :data:`RUN_FLAGS` and the built-in algorithms' shortcuts."""
    return {**RUN_FLAGS, **{flag: key for flag, (key, _) in SHORTCUTS.items()}}


def run_flags() -> dict:
    """:func:`parser_flags` and the shortcuts of every registered algorithm (this loads them)."""
    flags = parser_flags()
    for a in registry.algorithms():
        for name in a.shortcuts:
            flags[name] = f"{a.config_section}.{name}"
    return flags


def resolve_run_config(args):
    """The run config the parsed ``args`` ask for (:func:`mbmarl.pipeline.run_config.resolve`)."""
    from mbmarl.pipeline.run_config import resolve

    values = {key: getattr(args, flag, None) for flag, key in run_flags().items()}
    return resolve(getattr(args, "preset", None), args.config, values, args.set or [])


def _fmt(cell) -> str:
    if not cell or cell.get("mean") is None:
        return "-"
    if cell.get("ci95") is None:
        return f"{cell['mean']:.3g}"
    return f"{cell['mean']:.3g} ± {cell['ci95']:.2g}"


def results_table(summary: dict, title: str) -> None:
    from rich.table import Table

    t = Table(title=title)
    eps = summary.get("eval_epsilon") or 0
    cols = ["algorithm", "final avg reward", "success (any)", "success (per agent)",
            "mean steps (successes)", "steps (failures at limit)", "revisits"]
    if eps:
        cols += [f"ε {eps}: any", f"ε {eps}: per agent"]
    for col in cols:
        t.add_column(col, justify="left" if col == "algorithm" else "right")
    for row in summary["algorithms"].values():
        wild = row.get("explore", {})
        cells = [
            row["label"],
            _fmt(row.get("final_avg_reward")),
            _fmt(row.get("success_rate")),
            _fmt(row.get("agent_success_rate")),
            _fmt(row.get("mean_steps")),
            _fmt(row.get("first_censored_steps")),
            _fmt(row.get("revisit_fraction")),
        ]
        if eps:
            cells += [_fmt(wild.get("success_rate")), _fmt(wild.get("agent_success_rate"))]
        t.add_row(*cells)
    console().print(t)


def cmd_run(args) -> int:
    """The main job: collect -> offline -> online for every algorithm, evaluation."""
    from mbmarl.pipeline import resume, run

    t0 = time.perf_counter()
    timed = lambda m: log(f"[{time.perf_counter() - t0:6.1f} s] {m}")
    if args.resume is not None:
        given = [f for f in run_flags() if getattr(args, f, None) is not None]
        if given or args.config or args.set or args.preset:
            raise InputError("--resume continues with the saved config: drop the other options")
        summary = resume(
            args.resume, args.runs_dir, args.overwrite, log=timed, tensorboard=args.tensorboard
        )
    else:
        cfg = resolve_run_config(args)
        summary = run(cfg, args.runs_dir, args.overwrite, log=timed, tensorboard=args.tensorboard,
                      preset=args.preset or "paper")

    def human(s):
        results_table(
            s,
            f"{s['env']}, {s['agents']} agents, p = {s['comm_loss']}, {s['behaviors']} "
            f"behaviors, {len(s['seeds'])} seeds (mean ± 95 % CI; success over "
            f"{s['eval_trials']} episodes per seed, greedy and with ε on actions; revisits: "
            "fraction of steps back to one of the last 4 observations)",
        )
        print(f"run folder: {s['run_dir']} ({s['seconds']:.0f} s)")

    emit(args, summary, human)
    return 0


def cmd_evaluate(args) -> int:
    from mbmarl.pipeline import evaluate_run

    on = {k: getattr(args, k) for k in ("env", "field", "split")}
    on = on if any(v is not None for v in on.values()) else None
    shown = args.video or args.plot
    if shown:  # checked before the evaluation's minutes
        from mbmarl.pipeline.job import replayed
        from mbmarl.reporting.plots import check_figure_out
        from mbmarl.reporting.replay import check_video_path

        if args.video:
            check_video_path(args.video)
        if args.plot:
            check_figure_out(args.plot)
        replayed(args.run, args.show)
    out = evaluate_run(args.run, args.trials, log, args.epsilon, on)
    if shown:
        show_evaluation(args, on)
    def line(v):
        steps = "-" if v["mean_steps"] is None else round(v["mean_steps"], 1)
        return (f"{v['successes']}/{v['trials']} found (per agent "
                f"{v['agent_success_rate']:.3f}), mean steps {steps}, revisits "
                f"{v['revisit_fraction']:.2f}")

    def rows(s):
        out = []
        for a, v in s.items():
            out.append((a, line(v)))
            if "explore" in v:
                out.append((f"{a}, ε {v['explore']['epsilon']}", line(v["explore"])))
        return out

    emit(args, out, lambda s: table(f"evaluation of {args.run}", rows(s)))
    return 0


def show_evaluation(args, on) -> None:
    """``--video`` (the first seed's first trial) and ``--plot`` (every trial of the first seed
    over the field) of one of the run's algorithms, recorded apart from the evaluation."""
    import numpy as np

    from mbmarl.pipeline.job import record_trials

    env, name, res = record_trials(args.run, args.show, args.trials, on)
    if args.video:
        write_replay(args.video, env, res, name)
    if args.plot:
        from mbmarl.reporting.plots import plot_trajectories

        fld = env.fields[0] if hasattr(env, "fields") else getattr(env, "field", None)
        if fld is None:
            from mbmarl.support.errors import InputError

            raise InputError(f"--plot draws plume fields; {env.name} has none (use --video)")
        traj = np.asarray(res.trajectory)[..., :3] + fld.lower  # [trials, T + 1, n, 3]
        paths = [(traj[t, : int(res.steps[t, i]) + 1, i], bool(res.success[t, i]))
                 for t in range(traj.shape[0]) for i in range(traj.shape[2])]
        found = int(np.asarray(res.success).any(1).sum())
        plot_trajectories(fld, paths, args.plot,
                          title=f"{name}: the source found in {found}/{traj.shape[0]} trials "
                                f"(the first seed, every agent's path)")
        log(f"wrote {args.plot}")


def baseline(args):
    """The searcher the parsed ``args`` name (:func:`mbmarl.pipeline.searchers.run_searcher`);
    returns (summary dict, env, result, the searcher's options)."""
    from mbmarl.core.rollout import VIEWS
    from mbmarl.pipeline.searchers import run_searcher

    if getattr(args, "plot", None):  # its format and folder, before the trials
        from mbmarl.reporting.plots import check_figure_out

        check_figure_out(args.plot)
    video = getattr(args, "video", None)
    if video:
        from mbmarl.reporting.replay import check_video_path

        check_video_path(video)
    env = env_from_args(args)
    record = VIEWS if video else bool(getattr(args, "plot", None))
    summary, res, section = run_searcher(args.searcher, env, args.seed, args.trials,
                                         args.comm_loss, getattr(args, "set", None) or (),
                                         record=record, log=log)
    return summary, env, res, section


def write_replay(path, env, res, title: str, cells=None) -> None:
    """The first trial of a recorded result (a leading trials axis, on the host) as the video
    ``path``, with what its controller showed (``cells``: the belief's, for infotaxis)."""
    from mbmarl.reporting.replay import replay_frames, write_video

    views = (res.metrics or {}).get("views")
    first = None if views is None else {k: v[0] for k, v in views.items()}
    write_video(replay_frames(env, res.trajectory[0], res.steps[0], res.success[0], first, cells,
                              title=title), path)
    log(f"wrote {path}")


def cmd_baseline(args) -> int:
    import numpy as np

    summary, env, res, section = baseline(args)
    if args.plot:
        from mbmarl.reporting.plots import plot_trajectories

        traj = np.asarray(res.trajectory)[:, :, 0, :3] + env.field.lower
        ok = np.asarray(res.success)[:, 0]
        steps = np.asarray(res.steps)[:, 0]
        plot_trajectories(
            env.field,
            [(t[: s + 1], o) for t, s, o in zip(traj, steps, ok, strict=True)],
            args.plot,
            title=f"{args.searcher}: {summary['successes']}/{summary['trials']} found the source",
            belief=_final_belief(args, env, res, section),
        )
        log(f"wrote {args.plot}")
    if getattr(args, "video", None):
        import jax

        cells = None
        if args.searcher == registry.INFOTAXIS:  # its view is a belief over these cells
            from mbmarl.algos.infotaxis import build_model

            cells = np.asarray(build_model(env, section).cells)
        write_replay(args.video, env, jax.device_get(res), args.searcher, cells)
    emit(args, summary, lambda s: table(f"{args.searcher} searcher",  # per trial: --json only
                                        [(k, v) for k, v in s.items() if not isinstance(v, list)]))
    return 0


def _final_belief(args, env, res, section):
    cs = (res.metrics or {}).get("controller_state")
    if args.searcher != registry.INFOTAXIS or cs is None or not hasattr(cs, "logb"):
        return None
    from mbmarl.algos.infotaxis import final_belief

    return (*final_belief(env, section, cs), "final belief (trial 1, agent 1)")


def add_parsers(sub) -> None:
    bl = sub.add_parser("baseline", help="model-based searchers")
    bl.add_argument("searcher", choices=SEARCHERS, help="the model-based searcher to run")
    bl.add_argument("--trials", type=int, default=100, help="episodes (default 100)")
    bl.add_argument("--seed", type=int, default=0, help="the evaluation stream's seed")
    env_args(bl, agents=1)
    bl.add_argument("--comm-loss", type=float, default=MESSAGE_LOSS,
                    help=f"message loss p for searchers that talk (infotaxis; default "
                         f"{MESSAGE_LOSS})")
    bl.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="an option of the searcher's section, e.g. space_aware=true")
    bl.add_argument("--plot", help="draw trajectories over the field to this file")
    bl.add_argument("--video", help="animate the first trial to this file (.gif; .mp4 with "
                    "the video extra): the agents, their trails and, for infotaxis, the first "
                    "agent's belief over the source")
    bl.add_argument("--json", action="store_true", help=JSON_HELP)
    bl.set_defaults(func=cmd_baseline)

    run = sub.add_parser("run", help="the main job: collect, offline, online, evaluate")
    run.add_argument("--preset", default=None,
                     help="named configuration applied first (default: paper, the paper's "
                     "values); --config, the flags and --set override it")
    run.add_argument("--config", help="YAML, TOML or JSON file with run options")
    run.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any option, e.g. --set selector.gamma=0.9 (repeatable)",
    )
    run.add_argument("--runs-dir", default="runs", help="where run folders go (default: runs)")
    run.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    run.add_argument("--resume", metavar="NAME", help="continue the killed run NAME")
    run.add_argument(
        "--tensorboard",
        metavar="DIR",
        help="also write the online metrics as TensorBoard event files to DIR/<name>/<algorithm>/"
        "seed<s> (step: online episode; works with --resume)",
    )
    kinds = {"name": str, "env": str, "field": str, "wall": str, "split": str,
             "comm_loss": float}
    # a shortcut takes the type of its field
    kinds.update({flag: type(default) for flag, (_, default) in SHORTCUTS.items()})
    for flag, key in parser_flags().items():
        kw = {"choices": ENV_NAMES} if flag == "env" else {}
        text = FLAG_HELP.get(flag, f"the option {key} (see docs/ or the section's help)")
        default = default_of(key)
        run.add_argument(
            "--" + flag.replace("_", "-"), type=kinds.get(flag, int), default=None,
            help=f"{text} [{key}; default {'none' if default is None else default}]", **kw
        )
    run.add_argument("--json", action="store_true", help=JSON_HELP)
    run.set_defaults(func=cmd_run)

    ev = sub.add_parser(
        "evaluate", help="evaluate a run folder's trained agents (greedy and with ε on actions)"
    )
    ev.add_argument("run", help="a run folder")
    ev.add_argument("--trials", type=int, default=100, help="episodes per seed (default 100)")
    ev.add_argument("--epsilon", type=float, default=None,
                    help="the protocol's exploration on actions (default: the run's "
                    "eval_epsilon, 0.05); 0 evaluates greedy only")
    ev.add_argument("--env", choices=ENV_NAMES, default=None,
                    help="evaluate in another world than the run's (same sizes), e.g. "
                    "plume-family")
    ev.add_argument("--field", default=None, help="... on another field or field family")
    ev.add_argument("--split", default=None, help="... on a family's split (train, heldout)")
    ev.add_argument("--video", help="animate the first seed's first trial to this file (.gif; "
                    ".mp4 with the video extra), each agent's behavior in the caption")
    ev.add_argument("--plot", help="draw every trial of the first seed over the field to this "
                    "figure (.png, .pdf, .svg): where the agents went, who found the source")
    ev.add_argument("--show", default=None,
                    help="which of the run's algorithms --video and --plot show (default: "
                         "mbmarl)")
    ev.add_argument("--json", action="store_true", help=JSON_HELP)
    ev.set_defaults(func=cmd_evaluate)
