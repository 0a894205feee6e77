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

from mbmarl import loop


class Controller(NamedTuple):
    name: str
    init: Callable[[Any, Any], Any]
    act: Callable[[Any, Any, Any], tuple[Any, Any]]


class EpisodeResult(NamedTuple):
    success: jax.Array  # [..., n] bool
    steps: jax.Array  # [..., n] steps taken (to success, for the successful)
    returns: jax.Array  # [..., n]
    trajectory: Any  # [..., T+1, n, obs_dim] observations, or None
    metrics: dict | None = None  # :func:`mbmarl.metrics.episode_metrics`


def controller_hooks(controller: Controller, record: bool = False) -> loop.Hooks:
    """A controller as the loop kit's hooks (it learns nothing; optionally records the obs)."""

    def learn(key, carry, ep, s: loop.Step):
        return carry, ep, (s.next_obs if record else None)

    return loop.Hooks(
        begin=lambda key, carry, obs: controller.init(key, obs),
        act=lambda key, carry, ep, obs: controller.act(key, ep, obs),
        learn=learn,
    )


def rollout(env, params, controller: Controller, key, num_steps: int, record: bool = False):
    hooks = controller_hooks(controller, record)
    _, metrics, traj, state, ret = loop.run_episode(env, params, hooks, None, key, num_steps)
    if record:
        obs0, _ = env.reset(loop.reset_key(key), params)
        traj = jnp.concatenate([obs0[None], traj], axis=0)
    return EpisodeResult(state.success, state.steps, ret, traj, metrics)


@partial(jax.jit, static_argnums=(0, 2, 4, 5, 6))
def run_trials(env, params, controller, key, trials: int, num_steps: int, record: bool = False):
    """``trials`` independent episodes, vmapped; results have a leading trials axis."""
    keys = jax.random.split(key, trials)
    return jax.vmap(lambda k: rollout(env, params, controller, k, num_steps, record))(keys)


def summarize(result: EpisodeResult) -> dict:
    """Success by any agent per trial; mean steps of the first successful agent."""
    import numpy as np

    success = np.asarray(result.success).reshape(result.success.shape[0], -1)
    steps = np.asarray(result.steps).reshape(success.shape)
    any_success = success.any(axis=1)
    first = np.where(success, steps, np.iinfo(np.int32).max).min(axis=1)
    n = int(success.shape[0])
    k = int(any_success.sum())
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "mean_steps": float(first[any_success].mean()) if k else None,
    }


@partial(jax.jit, static_argnums=(0, 2, 5, 6))
def run_seed_trials(env, params, factory, trees, keys, trials: int, num_steps: int):
    """``trials`` episodes for each seed at once: ``factory(tree) -> Controller`` builds the
    controller from one seed's parameters; ``trees`` and ``keys`` have a leading seed axis.
    Compiles once per factory, however many seeds."""

    def one(tree, key):
        ctl = factory(tree)
        ks = jax.random.split(key, trials)
        return jax.vmap(lambda k: rollout(env, params, ctl, k, num_steps))(ks)

    return jax.vmap(one)(trees, keys)
