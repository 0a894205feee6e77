"""The one Q-learning core shared by the DQN collector, BCQ and the behavior selectors.

What differs between them is only how the bootstrap value of the next state is chosen, passed
in as ``next_value(q_params, target_params, batch) -> [B]``; the loss, optimizer step and the
target-network sync live here once.

Loss (the paper's DQN loss): 1/2 (q - (r + gamma * (1 - terminal) * y))^2, optionally Huber.
A transition cut by the step limit (truncated, not terminal) still bootstraps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from mbmarl.core.nets import apply_mlp


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array


class QState(NamedTuple):
    params: Any
    target: Any
    opt_state: Any
    updates: jax.Array  # number of gradient steps so far


def init_qstate(params, optimizer: optax.GradientTransformation) -> QState:
    return QState(params, params, optimizer.init(params), jnp.zeros((), jnp.int32))


def max_next(q_params, target_params, batch: Transition):
    """DQN: y = max_a' T(s', a')."""
    return apply_mlp(target_params, batch.next_obs).max(-1)


def td_loss(
    params,
    target_params,
    batch: Transition,
    gamma,
    next_value: Callable,
    huber=False,
    q_fn: Callable = apply_mlp,
):
    q_all = q_fn(params, batch.obs)
    q = jnp.take_along_axis(q_all, batch.action[:, None].astype(jnp.int32), axis=-1)[:, 0]
    y = jax.lax.stop_gradient(next_value(params, target_params, batch))
    target = batch.reward + gamma * (1.0 - batch.terminal.astype(jnp.float32)) * y
    err = q - target
    loss = optax.huber_loss(err).mean() if huber else 0.5 * (err**2).mean()
    return loss, {"q": q.mean(), "td": jnp.abs(err).mean()}


def q_update(
    qs: QState,
    batch: Transition,
    optimizer: optax.GradientTransformation,
    *,
    gamma: float,
    target_every: int,
    next_value: Callable = max_next,
    huber: bool = False,
    extra_loss: Callable | None = None,
    q_fn: Callable = apply_mlp,
):
    """One gradient step; the target network is loaded from Q after every ``target_every``
    updates. ``extra_loss(params, batch) -> (loss, metrics)`` adds terms (BCQ's imitation);
    ``q_fn(params, obs) -> [B, A]`` reads the Q-values out of ``params``."""

    def loss_fn(p):
        loss, metrics = td_loss(p, qs.target, batch, gamma, next_value, huber, q_fn)
        if extra_loss is not None:
            extra, more = extra_loss(p, batch)
            loss = loss + extra
            metrics = {**metrics, **more}
        return loss, metrics

    (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(qs.params)
    updates, opt_state = optimizer.update(grads, qs.opt_state, qs.params)
    params = optax.apply_updates(qs.params, updates)
    n = qs.updates + 1
    target = jax.tree_util.tree_map(
        lambda new, old: jnp.where(n % target_every == 0, new, old), params, qs.target
    )
    return QState(params, target, opt_state, n), {"loss": loss, **metrics}
