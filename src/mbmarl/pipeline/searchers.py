"""The searchers on their own (``mbmarl baseline NAME``): algorithms that need neither training
nor behaviors, run for a number of trials from the starts ``mbmarl run`` evaluates on."""

from __future__ import annotations

import time

from mbmarl.algos import registry
from mbmarl.core.comm import MESSAGE_LOSS, check_loss
from mbmarl.core.inputs import RunInputs
from mbmarl.core.rollout import VIEWS
from mbmarl.settings import config_files as C
from mbmarl.settings.limits import check_memory, rows_bytes, trials_bytes
from mbmarl.support.errors import InputError


def searchers() -> list[str]:
    """Algorithms that need neither training nor behaviors: they run on their own."""
    return [a.name for a in registry.algorithms() if a.standalone]


def searcher_section(algo, overrides=()):
    """The searcher's options from ``"key=value"`` overrides (``None`` for a searcher that has
    none; an override for it is refused). A key may name its section as ``mbmarl run``'s do
    (``infotaxis.threshold=0.5`` or ``threshold=0.5``)."""
    if algo.config is None:
        if overrides:
            raise InputError(f"{algo.name} has no options to --set")
        return None
    data = {}
    for text in overrides:
        path, value = C.parse_override(text)
        if len(path) > 1 and path[0] == algo.config_section:
            path = path[1:]
        C.merge(data, path, value)
    section = C.build(algo.config, data, f"{algo.config_section}.")
    section.validate()
    return section


def _view_bytes(env, ctl) -> int:
    """Bytes of one step's view of the controller's state, sized without running it."""
    import jax
    import numpy as np

    p = env.default_params()
    obs = jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), np.uint32), p)[0]
    shapes = jax.eval_shape(lambda o: ctl.view(ctl.init(jax.random.PRNGKey(0), o)), obs)
    return sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree_util.tree_leaves(shapes))


def run_searcher(name: str, env, seed: int = 0, trials: int = 100, comm_loss: float = MESSAGE_LOSS,
                 overrides=(), record: bool | str = False, log=print):
    """``trials`` episodes of the searcher ``name`` from the evaluation stream of ``seed``;
    returns ``(summary, result, section)``. Every check (capabilities, p, memory) comes before
    any work; ``record`` keeps the trajectories (for a plot; ``"views"``: and what the
    controller shows of its state at each step, for a replay)."""
    import jax

    from mbmarl.core.loop import phase_key
    from mbmarl.core.rollout import run_trials, summarize, summarize_report

    if trials < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    algo = registry.get(name)
    missing = algo.missing(env.spec.capabilities)
    if missing:
        where = ("source-tracking, -1d or -3d" if "hits" in missing
                 else "plume or two-region-*")
        raise InputError(f"{algo.name} needs {', '.join(missing)}: use --env {where}")
    if record and not getattr(env, "renders", True):
        raise InputError(f"--plot and --video draw a field; {env.name} has none")
    section = searcher_section(algo, overrides)
    check_loss(comm_loss, "--comm-loss")
    inputs = RunInputs(comm_loss=comm_loss if "comm" in algo.needs else None)
    need = trials_bytes(trials, 1, env.num_agents, env.obs_dim)
    if algo.memory is not None:
        need += algo.memory(env, section, trials)
    ctl = algo.controller(None, inputs, section, env)
    if record:
        need += rows_bytes(trials, env.max_steps, env.num_agents, env.obs_dim)
    if record == VIEWS and ctl.view is not None:
        need += float(trials) * env.max_steps * _view_bytes(env, ctl)
    check_memory(need, f"--trials {trials}")
    t0 = time.perf_counter()
    res = run_trials(env, env.default_params(), ctl, phase_key(seed, "evaluate"), trials,
                     env.max_steps, record, algo.sequential)
    summary = summarize(jax.device_get(res), env.max_steps)
    summary.update(summarize_report(jax.device_get(res.metrics or {})))
    log(f"{trials} trials of {algo.name} in {time.perf_counter() - t0:.1f} s")
    return summary, res, section
