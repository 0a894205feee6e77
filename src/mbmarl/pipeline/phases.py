"""The phases of a run as library functions, each owning its artifacts in the run folder:
collect -> data sets, offline -> behavior sets, online -> trained parameters, evaluate ->
results. Every algorithm is reached through the registry; nothing here names one.

Random streams (:func:`mbmarl.core.loop.phase_key`): seed s collects from ``(s, "collect")``, trains
offline from ``(s, "offline")``, trains algorithm a online (or runs it for its online curve)
from ``(s, "online", a)`` and evaluates from ``(s, "evaluate")``: every algorithm of a seed is
evaluated on the same start positions, none of which the training streams share.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos.dqn import collect_seeds
from mbmarl.algos.registry import Algorithm, get
from mbmarl.artifacts.data import load_dataset, save_dataset
from mbmarl.core import loop
from mbmarl.core.inputs import RunInputs
from mbmarl.core.rollout import run_seed_trials
from mbmarl.pipeline import checkpoint
from mbmarl.pipeline.behaviors import check_fits, load_behaviors, save_behaviors
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.offline import all_finite, dataset_provenance, train_offline
from mbmarl.reporting import stats
from mbmarl.support.errors import InputError


def collect_phase(env, cfg, folder: RunFolder, log=print) -> list:
    """Phase 1 for every seed at once (one compiled loop); saves each seed's data set (a
    resumed run loads the data sets it saved before)."""
    if all(folder.dataset(s).is_dir() for s in cfg.seed_list):
        log("collect: data sets found (resuming)")
        return [load_dataset(folder.dataset(s)) for s in cfg.seed_list]
    t0 = time.perf_counter()

    def progress(done, total, s):
        log(
            f"collect {done}/{total} x {cfg.seeds} seeds, seed {cfg.seed} mean return "
            f"{float(np.mean(s['returns'])):.1f}"
        )

    out = collect_seeds(env, cfg.collect, cfg.seed_list, progress)
    for s, (ds, _) in zip(cfg.seed_list, out, strict=True):
        if not folder.dataset(s).is_dir():  # a resumed run may have saved some already
            save_dataset(ds, folder.dataset(s))
    log(f"collected {cfg.seeds} data sets ({time.perf_counter() - t0:.0f} s)")
    return [ds for ds, _ in out]


def offline_phase(datasets, env, cfg, folder: RunFolder, log=print) -> list:
    """Phase 2 per seed; saves each seed's behavior set."""
    sets = []
    for s, ds in zip(cfg.seed_list, datasets, strict=True):
        if folder.behaviors(s).is_dir():  # a resumed run
            sets.append(load_behaviors(folder.behaviors(s)))
            continue
        t0 = time.perf_counter()
        provenance = dataset_provenance(folder.dataset(s), ds, env,
                                        shown=folder.relative(folder.dataset(s)))
        bs = train_offline(ds, env, cfg.offline, provenance=provenance, seed=s)
        save_behaviors(bs, folder.behaviors(s))
        sets.append(bs)
        log(
            f"seed {s}: {len(ds)} transitions, {bs.n} behaviors (mean pairwise KL "
            f"{bs.info['mean_pairwise_kl']:.3g}), plain BCQ return {bs.info['bcq_return']:.1f} "
            f"vs collection {bs.info['collection_return']:.1f} "
            f"({time.perf_counter() - t0:.0f} s)"
        )
    return sets


def cell_inputs(algo: Algorithm, cfg, behavior_set=None) -> RunInputs:
    """What the algorithm's record asks for, for one seed (or one cell of a sweep): its
    behaviors, the message-loss probability and its runtime settings (``algo.runtime``)."""
    section = cfg.section(algo) if algo.runtime else None
    return RunInputs(
        behaviors=behavior_set.arrays() if "behaviors" in algo.needs else None,
        comm_loss=jnp.float32(cfg.comm.loss) if "comm" in algo.needs else None,
        settings={k: jnp.asarray(getattr(section, k)) for k in algo.runtime},
    )


def algo_inputs(algo: Algorithm, cfg, behavior_sets) -> RunInputs:
    """:func:`cell_inputs` of every seed of the run, stacked."""
    sets = behavior_sets if "behaviors" in algo.needs else [None] * cfg.seeds
    return loop.stack([cell_inputs(algo, cfg, b) for b in sets])


def compiled_section(algo: Algorithm, section):
    """The section with its runtime fields at their defaults: those come in ``inputs``, so
    cells that differ only there share one compiled program."""
    if not algo.runtime:
        return section
    default = type(section)()
    return dataclasses.replace(section, **{k: getattr(default, k) for k in algo.runtime})


def _trainer(algo: Algorithm, env, section):
    return _cached_trainer(algo, env, compiled_section(algo, section))


@lru_cache(maxsize=16)
def _cached_trainer(algo: Algorithm, env, section):
    return algo.make_trainer(env, env.default_params(), section)


def train_online(algo: Algorithm, env, cfg, inputs: RunInputs, log=print, folder=None, sink=None,
                 milestone=None):
    """Online training of one learner for all seeds at once; returns (trained parameters
    stacked over seeds, per-episode metrics ``[K, episodes, ...]``). With a run ``folder``
    it checkpoints every ``cfg.checkpoint_every`` episodes and resumes from a checkpoint.
    A ``sink`` (:class:`mbmarl.reporting.tensorboard.TensorBoardSink`) gets every chunk's metrics
    as it
    arrives (after a resume, first the checkpoint's). ``milestone(carries, done)`` runs after
    every chunk, before its checkpoint (so a milestone is never skipped by a resume)."""
    init, run_chunk = _trainer(algo, env, cfg.section(algo))
    keys = jnp.stack([loop.phase_key(s, "online", algo.name) for s in cfg.seed_list])
    t0 = time.perf_counter()
    path = folder.checkpoint(algo.name) if folder is not None else None
    resume = None
    if path is not None and (path.exists() or path.is_symlink()):
        resume = _resume_from(path, algo, init, run_chunk, keys, inputs, cfg.online_episodes)
        log(f"{algo.name}: resuming after episode {resume[2]}")
        if sink is not None:
            sink.write(algo.name, loop.join(resume[1]), 0)
    saved = [resume[2] if resume else 0]
    last = [time.perf_counter()]

    def save(carries, parts, done):
        due = path is not None and (
            done - saved[0] >= cfg.checkpoint_every or done == cfg.online_episodes
        )
        # nothing of a diverged state is kept: the last finite checkpoint stays as it was
        if (due or milestone is not None and done in cfg.eval_at) and not all_finite(
            algo.params(carries)
        ):
            raise InputError(f"{algo.name}: online training diverged (NaN or inf parameters "
                              f"after {done} episodes)")
        if milestone is not None:
            milestone(carries, done)
        if due:
            checkpoint.save(path, algo.name, carries, parts, done)
            saved[0] = done

    def progress(done, total, out):
        if sink is not None:
            now = time.perf_counter()
            first = done - np.shape(out["avg_reward"])[1]
            sink.write(algo.name, out, first, now - last[0])
            last[0] = now
        log(
            f"{algo.name}: online episode {done}/{total} x {cfg.seeds} seeds "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    carries, metrics = loop.drive(
        init,
        run_chunk,
        keys,
        cfg.online_episodes,
        cfg.chunk,
        inputs,
        progress,
        resume=resume,
        checkpoint=save,
    )
    params = algo.params(carries)
    if not all_finite(params):
        raise InputError(f"{algo.name}: online training diverged (NaN or inf parameters)")
    return params, metrics


def _resume_from(path, algo: Algorithm, init, run_chunk, keys, inputs, episodes: int):
    """The checkpoint at ``path`` (:func:`checkpoint.load`), checked against what this run's
    learner makes: its carries, one chunk's metrics (traced, not run) and finite parameters."""
    like = loop.init_shapes(init, keys, inputs)
    ks = jax.vmap(lambda k: loop.run_keys(k, 1)[1])(keys)
    _, out = jax.eval_shape(jax.vmap(run_chunk, axis_name=loop.SEED_AXIS), like, ks, inputs)
    metrics_like = {k: (v.shape, v.dtype) for k, v in out.items()}
    resume = checkpoint.load(path, like, episodes, metrics_like)
    if not all_finite(algo.params(resume[0])):
        raise InputError(f"{path}: damaged checkpoint (NaN or inf parameters)")
    return resume


def online_phase(algos, env, cfg, behavior_sets, folder: RunFolder, log=print, sink=None) -> dict:
    """Phase 3 for every online learner; saves each seed's trained parameters. Returns the
    per-episode metrics ``{name: [K, episodes, ...]}`` (also handed to ``sink``, if any, as
    they arrive)."""
    online, trained = {}, {}
    for a in algos:
        if a.learns_online:
            inputs = algo_inputs(a, cfg, behavior_sets)
            at = milestone_hook(a, env, cfg, inputs, folder, log) if cfg.eval_at else None
            trained[a.name], online[a.name] = train_online(a, env, cfg, inputs, log, folder, sink,
                                                           at)
    for i, s in enumerate(cfg.seed_list):
        folder.save_params(s, {name: loop.unstack(p, i) for name, p in trained.items()})
    return online  # the checkpoints stay until the run folder is complete (pipeline.job)


def milestone_hook(algo: Algorithm, env, cfg, inputs, folder: RunFolder, log):
    """Evaluates ``algo`` by the protocol at every episode count of ``cfg.eval_at`` (from the
    parameters of that moment of the one run) into ``metrics/milestones.json``; a resumed run
    keeps the milestones it made before."""
    done_before = folder.read_milestones()

    def hook(carries, done):
        if done not in cfg.eval_at or str(done) in done_before.get(algo.name, {}):
            return
        ctl = controller_of(algo, env, cfg, algo.params(carries), inputs)
        rows = evaluate(env, {algo.name: ctl}, cfg.seed_list, cfg.eval_trials, cfg.eval_epsilon,
                        lambda m: log(f"after {done} online episodes: {m}"))[algo.name]
        done_before.setdefault(algo.name, {})[str(done)] = rows
        folder.write_milestones(done_before)

    return hook


@dataclass(frozen=True)
class ControllerFactory:
    """Builds one seed's controller from ``{"params", "inputs", "index"}`` (hashable: the
    compiled evaluation is cached on it)."""

    name: str
    section: object
    env: object

    def __call__(self, tree):
        return get(self.name).controller(tree["params"], tree["inputs"], self.section, self.env)

    @property
    def sequential(self) -> bool:  # or its section's (a selector over infotaxis)
        return get(self.name).sequential or bool(getattr(self.section, "sequential", False))


def controller_of(algo: Algorithm, env, cfg, params, inputs):
    """``(factory, trees stacked over seeds)`` for :func:`episodes_of`."""
    trees = {"params": params, "inputs": inputs, "index": jnp.arange(cfg.seeds)}
    return ControllerFactory(algo.name, compiled_section(algo, cfg.section(algo)), env), trees


def load_controllers(folder: RunFolder, cfg, env, algos) -> dict:
    """``{name: (factory, trees)}`` of the given algorithms from the run folder's files."""
    learners = [a.name for a in algos if a.learns_online]
    behavior_sets = None
    if any("behaviors" in a.needs for a in algos):
        behavior_sets = [load_behaviors(folder.behaviors(s)) for s in cfg.seed_list]
        for s, bs in zip(cfg.seed_list, behavior_sets, strict=True):
            check_fits(bs, env, folder.behaviors(s))
    saved = [folder.load_params(s, learners) for s in cfg.seed_list]
    out = {}
    for a in algos:
        params = loop.stack([p[a.name] for p in saved]) if a.learns_online else None
        out[a.name] = controller_of(a, env, cfg, params, algo_inputs(a, cfg, behavior_sets))
    return out


def episodes_of(env, controller, seeds, episodes: int, phase: str, name: str | None = None,
                epsilon: float = 0.0):
    """Per-episode metrics ``[K, episodes, ...]`` of a controller, seed s drawing from
    ``phase_key(s, phase, name)``, each action uniform with probability ``epsilon``."""
    factory, trees = controller
    keys = jnp.stack([loop.phase_key(s, phase, name) for s in seeds])
    res = run_seed_trials(env, env.default_params(), factory, trees, keys, int(episodes),
                          int(env.max_steps), jnp.float32(epsilon))
    return jax.device_get(res.metrics)


def record_trials(env, controller, seed: int, trials: int):
    """Seed ``seed``'s ``trials`` evaluation trials of ``controller`` (the starts
    :func:`evaluate` gives them), recorded with the controller's views: an ``EpisodeResult``
    with a leading trials axis, on the host."""
    from mbmarl.core.rollout import VIEWS, run_trials

    factory, trees = controller
    ctl = factory(jax.tree_util.tree_map(lambda x: x[0], trees))  # the first seed's
    res = run_trials(env, env.default_params(), ctl, loop.phase_key(seed, "evaluate"), trials,
                     int(env.max_steps), VIEWS, bool(getattr(factory, "sequential", False)))
    return jax.device_get(res)


def curve_episodes(folder, env, controller, seeds, episodes: int, name: str) -> dict:
    """The online episodes of a controller that learns nothing (its curve), kept in the run's
    checkpoints once flown (:func:`mbmarl.pipeline.checkpoint.kept`)."""
    def fits(got):
        return got.keys() >= {"avg_reward", "success_any"} and all(
            np.shape(v)[:2] == (len(seeds), episodes) for v in got.values())

    return checkpoint.kept(folder.checkpoints / f"{name}.curve.npz",
                           lambda: episodes_of(env, controller, seeds, episodes, "online", name),
                           "npz", fits)


def evaluate(env, controllers: dict, seeds, trials: int, epsilon: float = 0.0,
             log=print, keep=None) -> dict:
    """The evaluation protocol, the same for every controller: ``trials`` episodes per seed,
    the same starts for every algorithm of a seed, greedy and (``epsilon > 0``) again with each
    action replaced by a uniform one with probability ``epsilon`` (under ``"explore"``). With
    ``keep`` (a run's checkpoints folder) each controller's rows are kept there as they are
    made, and a rerun reads them instead of flying the trials again."""
    out = {}
    for name, ctl in controllers.items():
        def rows_of(ctl=ctl):
            rows = _protocol_rows(env, ctl, seeds, trials)
            if epsilon > 0:
                wild = _protocol_rows(env, ctl, seeds, trials, float(epsilon))
                for row, w in zip(rows, wild, strict=True):
                    row["explore"] = {"epsilon": float(epsilon), **w}
            return rows

        def fits(got):
            return (isinstance(got, list) and [r.get("seed") for r in got] == list(seeds)
                    and all(r.get("trials") == trials and ("explore" in r) == (epsilon > 0)
                            for r in got))

        rows = (rows_of() if keep is None
                else checkpoint.kept(keep / f"{name}.eval.json", rows_of, "json", fits))
        out[name] = rows
        found = ", ".join(f"{x['successes']}/{trials}" for x in rows)
        if epsilon > 0:
            found += f" (epsilon {epsilon}: " + ", ".join(
                f"{x['explore']['successes']}/{trials}" for x in rows) + ")"
        log(f"evaluate {name}: success {found}")
    return out


def _protocol_rows(env, ctl, seeds, trials: int, epsilon: float = 0.0) -> list[dict]:
    m = episodes_of(env, ctl, seeds, trials, "evaluate", epsilon=epsilon)
    limit = int(env.max_steps)
    rows = []
    for i, s in enumerate(seeds):
        found = m["steps_to_find"][i][m["success_any"][i]]
        first = np.where(m["success_any"][i], m["steps_to_find"][i], limit)
        rows.append(
            {
                "seed": s,
                "trials": trials,
                "successes": int(m["success_any"][i].sum()),
                "success_rate": float(m["success_any"][i].mean()),
                "agent_success_rate": float(np.mean(m["success"][i])),
                "mean_steps": float(found.mean()) if len(found) else None,
                "median_steps": float(np.median(found)) if len(found) else None,
                # failures counted at the step limit (reporting.stats): per agent, and the first
                "censored_steps": stats.censored_steps(m["success"][i], m["agent_steps"][i],
                                                       limit),
                "first_censored_steps": float(first.mean()),
                "survival": stats.survival(m["success"][i], m["agent_steps"][i], limit)["f"],
                "avg_reward": float(np.mean(m["avg_reward"][i])),
                "revisit_fraction": float(np.mean(m["revisit_fraction"][i])),
            }
        )
    return rows
