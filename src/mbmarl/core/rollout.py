"""Compiled episodes: any controller against any environment of the shared interface.

A controller is a pair of pure functions ``init(key, obs) -> cstate`` and
``act(key, cstate, obs) -> (actions, cstate)``; memoryless policies ignore ``cstate``.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mbmarl.core import loop


class Controller(NamedTuple):
    init: Callable[[Any, Any], Any]
    act: Callable[[Any, Any, Any], tuple[Any, Any]]
    # what a replay shows of the controller's state after each step (infotaxis: the first
    # agent's belief over the source); recorded with the trajectory
    view: Callable[[Any], Any] | None = None
    # numbers per agent the controller reports of its final state (infotaxis: how well its
    # model fits the readings); a result's ``metrics[REPORT + name]``
    report: Callable[[Any], dict] | None = None


class EpisodeResult(NamedTuple):
    success: jax.Array  # [..., n] bool
    steps: jax.Array  # [..., n] steps taken (to success, for the successful)
    returns: jax.Array  # [..., n]
    trajectory: Any  # [..., T+1, n, obs_dim] observations, or None
    metrics: dict | None = None  # :func:`mbmarl.core.metrics.episode_metrics`


REPORT = "report_"  # the metrics a controller reports (Controller.report), by this prefix
REVISIT_WINDOW = 4  # a new observation equal to one of the last 4: a loop of 1 to 4 steps


class Watch(NamedTuple):
    """What evaluation keeps beside the controller's state: the last observations of each agent
    and how many of its steps went back to one of them."""

    recent: jax.Array  # [REVISIT_WINDOW, n, D], newest first (NaN: nothing yet)
    revisits: jax.Array  # [n] steps whose new observation repeats a recent one
    active: jax.Array  # [n] steps taken while not done


def watch_init(obs) -> Watch:
    recent = jnp.full((REVISIT_WINDOW, *obs.shape), jnp.nan, obs.dtype).at[0].set(obs)
    zeros = jnp.zeros(obs.shape[0], jnp.int32)
    return Watch(recent, zeros, zeros)


def watch_step(w: Watch, s: loop.Step) -> Watch:
    # Memoryless policies on a static field loop when they see an observation again; the
    # observation (position and reading) stands for the position, for every environment.
    again = jnp.all(w.recent == s.next_obs[None], axis=-1).any(axis=0) & s.active
    recent = jnp.concatenate([s.next_obs[None], w.recent[:-1]], axis=0)
    return Watch(recent, w.revisits + again, w.active + s.active)


def with_exploration(controller: Controller, epsilon, num_actions: int) -> Controller:
    """The controller with each agent's action replaced by a uniform one with probability
    ``epsilon`` (the evaluation protocol's small fixed exploration). A number ``<= 0`` returns
    it as is; a traced ``epsilon`` gives one program for every value, whose draws at 0 are
    the controller's own (it gets the step's key unsplit, as without exploration)."""
    if isinstance(epsilon, int | float) and epsilon <= 0:
        return controller

    def act(key, cs, obs):
        k_ctl, k_coin, k_rand = jax.random.split(key, 3)
        eps = jnp.asarray(epsilon, jnp.float32)
        actions, cs = controller.act(jnp.where(eps > 0, k_ctl, key), cs, obs)
        n = actions.shape[0]
        coin = jax.random.uniform(k_coin, (n,)) < eps
        rand = jax.random.randint(k_rand, (n,), 0, num_actions)
        return jnp.where(coin, rand, actions).astype(actions.dtype), cs

    return controller._replace(act=act)


VIEWS = "views"  # ``record=VIEWS``: the observations and the controller's views


def _views(controller: Controller, record) -> bool:
    return record == VIEWS and controller.view is not None


def controller_hooks(controller: Controller, record: bool | str = False) -> loop.Hooks:
    """A controller as the loop kit's hooks: it learns nothing, its episode adds the fraction
    of steps that revisit a recent observation (``revisit_fraction``), optionally records the
    observations and keeps the controller's final state (``metrics["controller_state"]``)."""

    def begin(key, carry, obs):
        return controller.init(key, obs), watch_init(obs)

    def act(key, carry, ep, obs):
        actions, cs = controller.act(key, ep[0], obs)
        return actions, (cs, ep[1])

    def learn(key, carry, ep, s: loop.Step):
        out = None
        if record:
            views = _views(controller, record)
            out = (s.next_obs, controller.view(ep[0])) if views else s.next_obs
        return carry, (ep[0], watch_step(ep[1], s)), out

    def end(key, carry, ep, outs, state):
        w = ep[1]
        more = {"revisit_fraction": w.revisits.sum() / jnp.maximum(w.active.sum(), 1)}
        if controller.report is not None:  # flat, as every metric (a run keeps them as npz)
            more.update({REPORT + k: v for k, v in controller.report(ep[0]).items()})
        if record:  # what a plot may show beside the path (infotaxis: the final beliefs)
            more["controller_state"] = ep[0]
        return carry, more

    return loop.Hooks(begin=begin, act=act, learn=learn, end=end)


def rollout(env, params, controller: Controller, key, num_steps: int,
            record: bool | str = False):
    hooks = controller_hooks(controller, record)
    stop = 0 if record else loop.segment(num_steps)  # no steps after the end (nothing stacked)
    _, metrics, traj, state, ret = loop.run_episode(
        env, params, hooks, None, key, num_steps, stop_early=stop
    )
    if record:
        if _views(controller, record):
            traj, metrics = traj[0], {**metrics, "views": traj[1]}  # views: [T, ...]
        obs0, _ = env.reset(loop.reset_key(key), params)
        traj = jnp.concatenate([obs0[None], traj], axis=0)
    return EpisodeResult(state.success, state.steps, ret, traj, metrics)


def over(sequential: bool):
    """``f -> f`` over a leading axis: vmapped, or (``sequential``) one element after another,
    each episode ending when it ends (a vmapped batch runs as long as its slowest)."""
    if sequential:
        return lambda f: (lambda xs: jax.lax.map(f, xs))
    return jax.vmap


@partial(jax.jit, static_argnums=(0, 2, 4, 5, 6, 7))
def run_trials(env, params, controller, key, trials: int, num_steps: int,
               record: bool | str = False,
               sequential: bool = False):
    """``trials`` independent episodes, vmapped (``sequential``: one after another, each
    ending when it ends); results have a leading trials axis."""
    keys = jax.random.split(key, trials)
    return over(sequential)(lambda k: rollout(env, params, controller, k, num_steps, record))(keys)


def summarize(result: EpisodeResult, limit: int | None = None) -> dict:
    """Success by any agent per trial and per agent; mean steps of the first successful agent,
    and per agent with each failure counted at the step limit (a mean over successes alone
    favours a searcher that succeeds only from easy starts)."""
    import numpy as np

    success = np.asarray(result.success).reshape(result.success.shape[0], -1)
    steps = np.asarray(result.steps).reshape(success.shape)
    any_success = success.any(axis=1)
    first = np.where(success, steps, np.iinfo(np.int32).max).min(axis=1)
    n = int(success.shape[0])
    k = int(any_success.sum())
    out = {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "mean_steps": float(first[any_success].mean()) if k else None,
    }
    if limit is not None:  # ``limit``: the episodes' step limit
        out["agent_success_rate"] = float(success.mean())
        out["agent_steps_failures_at_limit"] = float(np.where(success, steps, limit).mean())
        # per trial (the unit a paired comparison on the same starts needs)
        out["agent_success_by_trial"] = [float(v) for v in success.mean(axis=1)]
    return out


def summarize_report(metrics: dict) -> dict:
    """A controller's reported numbers (the metrics ``REPORT + name``, each ``[trials, n]``,
    NaN where an agent has none) as the mean over trials and agents, the mean per trial, and
    the share of agents below 0 (where the one reported today, infotaxis's ``model_fit``,
    says its model explains the readings worse than readings with no place in them); None
    where nothing is finite."""
    import numpy as np

    def mean(v):
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else None

    out = {}
    for key, v in metrics.items():
        if not key.startswith(REPORT):
            continue
        name = key[len(REPORT):]
        v = np.asarray(v, np.float64).reshape(np.shape(v)[0], -1)
        out[name] = mean(v)
        ok = v[np.isfinite(v)]
        out[f"{name}_below_zero"] = float((ok < 0).mean()) if ok.size else None
        out[f"{name}_by_trial"] = [mean(row) for row in v]
    return out


@partial(jax.jit, static_argnums=(0, 2, 5, 6))
def run_seed_trials(env, params, factory, trees, keys, trials: int, num_steps: int,
                    epsilon=0.0):
    """``trials`` episodes for each seed at once: ``factory(tree) -> Controller`` builds the
    controller from one seed's parameters; ``trees`` and ``keys`` have a leading seed axis;
    ``epsilon`` the protocol's exploration (:func:`with_exploration`). Compiles once per
    factory, however many seeds and whichever epsilon (greedy and explored: one program)."""

    # a factory that asks for it (``sequential``) runs its seeds and trials one after another,
    # each episode ending when it ends; the same keys, so the same starts
    each = over(getattr(factory, "sequential", False))

    def one(tree, key):
        ctl = with_exploration(factory(tree), epsilon, env.num_actions)
        ks = jax.random.split(key, trials)
        return each(lambda k: rollout(env, params, ctl, k, num_steps))(ks)

    return each(lambda tk: one(*tk))((trees, keys))
