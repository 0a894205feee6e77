"""MAAC's networks, their exploration and the per-agent update (:mod:`mbmarl.algos.maac` is
the algorithm: its settings, the online loop over the lossy link, the controller): the actor
and the centralized critic, the discrete move from an actor's vector plus Ornstein-Uhlenbeck
noise, the received joint state and action in the critic's order, the losses, and one update of
every agent's actor and critic from its own replay buffer."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.core import buffer as rb
from mbmarl.core import loop
from mbmarl.core.comm import CommState, selector_inputs
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes

if TYPE_CHECKING:
    from mbmarl.algos.maac import MAACConfig


class MTransition(NamedTuple):
    """One agent's view of one step (leading agent axis when stacked)."""

    states: jax.Array  # [n * D] joint state as last received, own first
    actions: jax.Array  # [n * A] joint action as last received, own first
    reward: jax.Array  # []
    next_states: jax.Array  # [n * D]
    terminal: jax.Array  # [] bool


class MAACCarry(NamedTuple):
    actor: dict  # every leaf [n, ...]
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: object
    critic_opt: object
    buf: rb.Buffer  # data [n, capacity, ...], pos [n], size [n]
    updates: jax.Array  # [n] int32, updates performed per agent


# ---------------------------------------------------------------------------------------------
# Networks and exploration


def actor_forward(actor_params: dict, obs):
    """One agent's actor: ``obs [..., D] -> [..., A]`` in [-1, 1]."""
    return apply_mlp(actor_params, obs, out=jnp.tanh)


def critic_forward(critic_params: dict, states, actions):
    """One agent's critic: flat joint views ``[..., n D]``, ``[..., n A]`` -> ``[...]``."""
    return apply_mlp(critic_params, jnp.concatenate([states, actions], axis=-1))[..., 0]


def discrete_move(actor_out, noise):
    """The environment move: ``argmax(actor output + noise)`` per agent."""
    return jnp.argmax(actor_out + noise, axis=-1).astype(jnp.int32)


def ou_step(key, x, theta, sigma):
    """Ornstein-Uhlenbeck step with mean 0 and dt = 1."""
    return x - theta * x + sigma * jax.random.normal(key, x.shape)


def rotate(last):
    """``[receiver, sender, ...] -> [receiver, n * ...]``, own entry first (as selector_inputs)."""
    n = last.shape[0]
    return selector_inputs(CommState(last, jnp.ones((n, n), bool)))


def init_agents(key, env, cfg: MAACConfig):
    """Per-agent (actor, critic) parameters, stacked on a leading agent axis."""
    n, d, a = env.num_agents, env.obs_dim, env.num_actions
    scale = np.asarray(env.obs_scale(), np.float32)
    critic_scale = np.concatenate([np.tile(scale, n), np.ones(n * a, np.float32)])
    k_actor, k_critic = jax.random.split(key)
    actor = jax.vmap(lambda k: init_mlp(k, mlp_sizes(d, cfg.actor_hidden, a), scale))(
        jax.random.split(k_actor, n)
    )
    critic = jax.vmap(
        lambda k: init_mlp(k, mlp_sizes(n * (d + a), cfg.critic_hidden, 1), critic_scale)
    )(jax.random.split(k_critic, n))
    return actor, critic


# ---------------------------------------------------------------------------------------------
# The per-agent update


def _soft(tau, new, target):
    return jax.tree_util.tree_map(lambda x, y: tau * x + (1.0 - tau) * y, new, target)


def make_losses(env, cfg: MAACConfig):
    """``(critic_loss, actor_loss)`` of agent ``i`` on its minibatch, each ``(params, ...) ->
    scalar``: critic mean (Q - y)^2 with y from the target networks, actor -mean Q with the
    agent's own action replaced by its actor's."""
    n, d, a = env.num_agents, env.obs_dim, env.num_actions

    def critic_target(i, t_critic, batch, t_actor_all):
        b = batch.reward.shape[0]
        order = (i + jnp.arange(n)) % n  # view position k holds agent (i + k) mod n
        t_actors = jax.tree_util.tree_map(lambda x: x[order], t_actor_all)
        next_states = batch.next_states.reshape(b, n, d)
        next_actions = jax.vmap(actor_forward, in_axes=(0, 1), out_axes=1)(t_actors, next_states)
        q_next = critic_forward(t_critic, batch.next_states, next_actions.reshape(b, n * a))
        not_term = 1.0 - batch.terminal.astype(jnp.float32)
        return jax.lax.stop_gradient(batch.reward + cfg.gamma * not_term * q_next)

    def critic_loss(cp, batch, y):
        return ((critic_forward(cp, batch.states, batch.actions) - y) ** 2).mean()

    def actor_loss(ap, cp, batch):
        b = batch.reward.shape[0]
        own_states = batch.states.reshape(b, n, d)[:, 0]
        acts = batch.actions.reshape(b, n, a).at[:, 0].set(actor_forward(ap, own_states))
        return -critic_forward(cp, batch.states, acts.reshape(b, n * a)).mean()

    return critic_target, critic_loss, actor_loss


def make_diagnostics(env, cfg: MAACConfig):
    """``diagnostics(carry, batch [n, B, ...]) -> {critic_loss, actor_loss, q_values}``, each the
    mean over the agents of the current networks' value on their minibatch (no update)."""
    critic_target, critic_loss, actor_loss = make_losses(env, cfg)

    def one(i, actor, critic, t_critic, batch, t_actor_all):
        y = critic_target(i, t_critic, batch, t_actor_all)
        q = critic_forward(critic, batch.states, batch.actions).mean()
        return critic_loss(critic, batch, y), actor_loss(actor, critic, batch), q

    def diagnostics(c, batch):
        out = jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None))(
            jnp.arange(env.num_agents), c.actor, c.critic, c.target_critic, batch, c.target_actor
        )
        return dict(zip(("critic_loss", "actor_loss", "q_values"), out, strict=True))

    return diagnostics


def make_update(env, cfg: MAACConfig, actor_opt, critic_opt):
    """``update(carry_parts, batch [n, B, ...], do [n]) -> carry_parts`` for all agents."""
    n = env.num_agents
    critic_target, critic_loss, actor_loss = make_losses(env, cfg)

    def one(i, actor, critic, t_actor, t_critic, a_opt, c_opt, updates, batch, do, t_actor_all):
        y = critic_target(i, t_critic, batch, t_actor_all)
        c_grads = jax.grad(critic_loss)(critic, batch, y)
        c_upd, c_opt_new = critic_opt.update(c_grads, c_opt, critic)
        critic_new = optax.apply_updates(critic, c_upd)
        a_grads = jax.grad(actor_loss)(actor, critic_new, batch)
        a_upd, a_opt_new = actor_opt.update(a_grads, a_opt, actor)
        actor_new = optax.apply_updates(actor, a_upd)

        new = (
            actor_new,
            critic_new,
            _soft(cfg.tau, actor_new, t_actor),
            _soft(cfg.tau, critic_new, t_critic),
            a_opt_new,
            c_opt_new,
            updates + 1,
        )
        old = (actor, critic, t_actor, t_critic, a_opt, c_opt, updates)
        return loop.masked(do, new, old)

    def update(c: MAACCarry, batch: MTransition, do):
        out = jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None))(
            jnp.arange(n),
            c.actor,
            c.critic,
            c.target_actor,
            c.target_critic,
            c.actor_opt,
            c.critic_opt,
            c.updates,
            batch,
            do,
            c.target_actor,
        )
        actor, critic, t_actor, t_critic, a_opt, c_opt, updates = out
        return c._replace(
            actor=actor,
            critic=critic,
            target_actor=t_actor,
            target_critic=t_critic,
            actor_opt=a_opt,
            critic_opt=c_opt,
            updates=updates,
        )

    return update
