"""``mbmarl run``: collect -> offline -> online for every chosen algorithm, evaluation, a run
folder (layout in :mod:`mbmarl.pipeline.folder`); ``mbmarl evaluate``: reload and evaluate.

Per seed s (``seed`` .. ``seed + seeds - 1``): phase 1 collects a data set with the DQN, phase 2
trains BCQ, R&ESN and the filter on it, phase 3 trains every online learner for
``online_episodes`` episodes, all seeds at once (vmapped). Algorithms that do not learn online
(plain BCQ, model-based searchers) are run for the same number of episodes so every algorithm
has a curve. Then every algorithm is evaluated over ``eval_trials`` episodes per seed with the
same number of agents (success: any agent finds the source). Each of those two kinds of work is
kept in the run's checkpoints as it finishes, controller by controller, so a resumed run does
not do it again.
"""

from __future__ import annotations

import shutil
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mbmarl.algos import registry
from mbmarl.artifacts.folders import (
    atomic_folder,
    name_lock,
    partial_folders,
    safe_name,
    write_json,
)
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.pipeline import phases, run_report
from mbmarl.pipeline.folder import FORMAT, RunFolder
from mbmarl.settings.limits import check_memory, trials_bytes
from mbmarl.support.errors import InputError


def run(cfg, runs_dir="runs", overwrite=False, log=print, tensorboard=None,
        preset: str | None = None) -> dict:
    """Run the whole job; returns the summary (also written to the run folder); ``preset``
    names the preset the config was resolved from (recorded in config.json). With
    ``tensorboard`` (a folder), the online metrics also go to TensorBoard event files under
    ``<tensorboard>/<name>/<algorithm>/seed<s>`` (:mod:`mbmarl.reporting.tensorboard`)."""
    cfg.validate()
    algos = cfg.chosen(log)  # before any work: the environment can serve them
    board = _board_dir(tensorboard, cfg.name)
    out = Path(runs_dir) / cfg.name
    with name_lock(runs_dir, cfg.name):
        if out.exists() and not overwrite:
            raise InputError(f"{out}: run folder exists (choose another --name or --overwrite)")
        for left in partial_folders(out):
            log(f"note: {left} holds an interrupted run of this name (--resume continues it)")
        with (
            atomic_folder(out, overwrite=True, kind=FORMAT) as tmp,
            _sink(board, cfg, False, log) as sink,
        ):
            summary = _run(cfg, algos, RunFolder(tmp), log, sink, preset)
        _drop_checkpoints(out)
    summary["run_dir"] = str(out)
    return summary


def resume(name: str, runs_dir="runs", overwrite=False, log=print, tensorboard=None) -> dict:
    """Continue a run that was killed (its temporary folder is still there) from its saved
    config, phases and checkpoints; the result is what the uninterrupted run gives. With
    ``tensorboard``, only what the event files there lack is written (no episode twice)."""
    safe_name(name, "run name")
    board = _board_dir(tensorboard, name)
    out = Path(runs_dir) / name
    with name_lock(runs_dir, name):
        left = partial_folders(out)
        if not left:
            raise InputError(f"{out}: no interrupted run of this name to resume")
        cfg, _ = RunFolder(left[0]).read_config(complete=False)
        preset = RunFolder(left[0]).preset()
        if out.exists() and not overwrite:
            raise InputError(f"{out}: run folder exists (pass --overwrite to replace it)")
        log(f"resuming {out} from {left[0].name}")
        try:
            with (
                atomic_folder(out, overwrite=True, reuse=left[0], kind=FORMAT) as tmp,
                _sink(board, cfg, True, log) as sink,
            ):
                summary = _run(cfg, cfg.chosen(log), RunFolder(tmp), log, sink, preset)
        except InputError as exc:  # atomic_folder keeps a reused folder: say so
            raise InputError(f"{exc} ({left[0].name} is kept as it was)") from None
        _drop_checkpoints(out)
    summary["run_dir"] = str(out)
    return summary


def _drop_checkpoints(out: Path) -> None:
    """The checkpoints of a run folder now complete: until it was, they were what a resume
    continues from (an interrupt during the evaluation included); its parameters say it all
    now."""
    shutil.rmtree(RunFolder(out).checkpoints, ignore_errors=True)


def _board_dir(tensorboard, name: str):
    if tensorboard is None:
        return None
    from mbmarl.reporting.tensorboard import check_dir

    return check_dir(tensorboard, name)


@contextmanager
def _sink(board, cfg, resumed: bool, log):
    """The TensorBoard sink of a run (``None`` without a folder), closed at the end."""
    if board is None:
        yield None
        return
    from mbmarl.reporting.tensorboard import TensorBoardSink

    sink = TensorBoardSink(board, cfg.seed_list, cfg.agents, cfg.max_steps, resume=resumed)
    if not resumed and board.is_dir() and any(board.rglob("events.out.tfevents.*")):
        log(f"note: {board} already holds TensorBoard event files; this run adds its own")
    log(f"tensorboard: writing online metrics to {board}")
    try:
        yield sink
    finally:
        sink.close()


def execute(cfg, algos, folder: RunFolder, log=print, sink=None) -> dict:
    """The whole job in ``folder`` (data sets and behavior sets already there are used as
    they are); returns the summary. :func:`run` and :func:`resume` wrap it in a run folder."""
    return _run(cfg, algos, folder, log, sink)


def _run(cfg, algos, folder: RunFolder, log, sink=None, preset=None) -> dict:
    t_start = time.perf_counter()
    env = make_env(cfg.env_spec())
    folder.write_config(cfg, env.spec, preset)
    seeds = cfg.seed_list

    datasets, behavior_sets = [], []
    if any("behaviors" in a.needs for a in algos):
        datasets = phases.collect_phase(env, cfg, folder, log)
        behavior_sets = phases.offline_phase(datasets, env, cfg, folder, log)
        if sink is not None:
            sink.write_offline([bs.info.get("training", []) for bs in behavior_sets])

    online = phases.online_phase(algos, env, cfg, behavior_sets, folder, log, sink)

    controllers = phases.load_controllers(folder, cfg, env, algos)  # proves the files reload
    for a in algos:
        if not a.learns_online:
            t0 = time.perf_counter()
            online[a.name] = phases.curve_episodes(folder, env, controllers[a.name], seeds,
                                                   cfg.online_episodes, a.name)
            seconds = time.perf_counter() - t0
            if sink is not None:
                sink.write(a.name, online[a.name], 0, seconds)
            log(f"{a.name}: {cfg.online_episodes} episodes x {len(seeds)} seeds ({seconds:.0f} s)")

    evaluation = phases.evaluate(
        env, controllers, seeds, cfg.eval_trials, cfg.eval_epsilon, log, keep=folder.checkpoints
    )
    run_report.write_metrics(folder, online, seeds, evaluation)
    summary = run_report.summarize_run(cfg, algos, online, evaluation)
    summary["seconds"] = time.perf_counter() - t_start
    curves = [ds["episode_avg_reward"] for ds in datasets]
    summary["collection_avg_reward"] = (
        float(np.mean([c.mean() for c in curves])) if curves else None
    )
    write_json(folder.summary, summary)
    run_report.figures(folder, cfg, algos, online, curves, behavior_sets, env)
    return summary


def _reloaded(path, trials: int, on: dict | None):
    """``(folder, config, spec, env)`` of a run folder, in another world with ``on``."""
    folder = RunFolder(path)
    cfg, spec = folder.read_config()
    check_memory(trials_bytes(trials, cfg.seeds, cfg.agents), f"--trials {trials}")
    env = make_env(spec)
    if on:
        trained = env
        name = on.get("env") or spec.env
        field = on.get("field") or (spec.field if name == spec.env else None)
        spec = env_spec(name, field, spec.agents, spec.max_steps, wall=spec.wall,
                        split=on.get("split"))
        env = make_env(spec)
        if (env.obs_dim, env.num_actions) != (trained.obs_dim, trained.num_actions):
            raise InputError(f"{spec.env} has observations of {env.obs_dim} and "
                              f"{env.num_actions} actions; the run was trained with "
                              f"{trained.obs_dim} and {trained.num_actions}")
    return folder, cfg, spec, env


def _evaluated(cfg, spec) -> list:
    """The run's algorithms and the default model-based searchers its world serves beside."""
    algos = cfg.chosen()
    for a in registry.algorithms():
        beside = a.default and a.standalone
        if beside and a not in algos and not a.missing(spec.capabilities):
            algos.append(a)
    return algos


def replayed(path, algorithm: str | None, cfg=None, spec=None) -> str:
    """The algorithm of the run a replay shows (``None``: MBMARL where the run trained it),
    or one line naming the ones it has: checked before any work (``cfg``, ``spec``: the run's,
    when already read)."""
    if cfg is None:
        cfg, spec = RunFolder(path).read_config()
    names = [a.name for a in _evaluated(cfg, spec)]
    name = algorithm or (registry.MBMARL if registry.MBMARL in names else names[0])
    if name not in names:
        raise InputError(f"{path}: no {name!r} to replay (the run has {', '.join(names)})")
    return name


def record_trials(path, algorithm: str | None, trials: int, on: dict | None = None):
    """One of the run's algorithms on its first seed's ``trials`` evaluation trials (the
    starts ``evaluate --trials trials`` gives them), recorded with what its controller shows
    after each step (MBMARL: every agent's behavior): ``(env, algorithm, result)``."""
    from mbmarl.settings.limits import rows_bytes

    folder, cfg, spec, env = _reloaded(path, trials, on)
    name = replayed(path, algorithm, cfg, spec)
    check_memory(rows_bytes(trials, env.max_steps, env.num_agents, env.obs_dim),
                 f"recording --trials {trials}")
    controller = phases.load_controllers(folder, cfg, env, [registry.get(name)])[name]
    return env, name, phases.record_trials(env, controller, cfg.seed_list[0], trials)


def evaluate_run(path, trials: int, log=print, epsilon: float | None = None,
                 on: dict | None = None) -> dict:
    """Reload a run folder and evaluate its algorithms, with the default model-based searchers
    the environment serves beside them; pooled counts over seeds. ``on`` evaluates them in
    another world than the one they were trained in (``{"env", "field", "split"}``, the run's
    agents and step limit; a field family's held-out split, say): it must have the run's
    observation and action sizes."""
    if trials < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    if epsilon is not None and not 0 <= epsilon <= 1:
        raise InputError(f"--epsilon must be in [0, 1], got {epsilon}")
    folder, cfg, spec, env = _reloaded(path, trials, on)
    algos = _evaluated(cfg, spec)
    controllers = phases.load_controllers(folder, cfg, env, algos)
    eps = cfg.eval_epsilon if epsilon is None else epsilon
    evaluation = phases.evaluate(env, controllers, cfg.seed_list, trials, eps, log)
    return run_report.pooled_evaluation(evaluation)
