"""Baseline (ii): MAAC, the multi-agent actor-critic of Lowe et al. 2017 (MADDPG) [28], under
lossy communication (Sect. III "Comparison Plan" and "Training and Testing Setup").

Every agent has its OWN actor, critic, target copies, Adam states and replay buffer (stacked on
a leading agent axis, every per-agent computation vmapped over it). All agents act in the same
environment episode.

Networks (the paper):

- actor mu_i(s_i) on the agent's own state: ``Linear(256) -> ReLU -> Linear(A) -> Tanh``, a
  vector in [-1, 1]^A (A = ``env.num_actions``);
- centralized critic Q_i(x_i, a_i) on all agents' states and actions *as agent i last received
  them*: ``Linear(256) -> ReLU -> Linear(256) -> ReLU -> Linear(1)``. Input: agent i's own state
  first, then the others' (order i+1, i+2, ... mod n, as :func:`mbmarl.core.comm.selector_inputs`),
  then the actions in the same order; states divided by ``env.obs_scale()``;
- critic lr 0.005, actor lr 0.001 (Adam), gamma 0.99.

Registered as the algorithm ``maac`` (config section ``[maac]``; p from ``[comm]``).

Communication (:mod:`mbmarl.core.comm`, failure probability ``p = inputs.comm_loss``, a runtime
value): after every
environment step each agent sends (its new state, the action it just took) to every other agent,
each directed message lost with probability p (one :func:`comm_step` per step; the last received
actions are kept in an array ``[receiver, sender, A]`` updated with the same arrival mask as the
states). At reset every agent knows every start state (``comm_init``) and the last received
actions are zero. Agent i's transition of step t is (its view of the joint state before the step,
its view of the joint action after the step's messages, its own reward, its view of the joint
state after the step's messages, its own terminal flag).
An agent that is isolated at a step (:func:`comm.isolated`: no message from any other agent
arrived) performs no update at that step: its actor, critic, target networks and Adam states are
left exactly as they were. With p = 1 and two or more agents nobody ever updates; a single agent
is never isolated (plain DDPG).

Choices the paper leaves open:

- exploration: Ornstein-Uhlenbeck noise [30] per agent and action component,
  ``x <- x + theta (0 - x) + sigma N(0, 1)`` (dt = 1), theta 0.15, sigma 0.2, reset to 0 at the
  start of every episode, not decayed;
- the discrete move is ``argmax(mu_i(s_i) + noise)``; the action vector the critics see (own and
  sent to the others) is ``clip(mu_i(s_i) + noise, -1, 1)``, DDPG on the continuous vector; the
  greedy evaluation :func:`controller` moves ``argmax(mu_i(s_i))``;
- updates (MADDPG): critic target y = r_i + gamma (1 - terminal_i) Q'_i(x'_i, a'), where a' is the
  target actors' actions on the next states in agent i's view (centralized training: agent i
  may evaluate every agent's target actor, as in MADDPG); a step cut by the step limit still
  bootstraps. Critic loss mean (Q - y)^2; actor loss -mean Q_i(x_i, a with own action replaced
  by mu_i(s_i)) using the just-updated critic; gradients clipped to global norm 0.5 per network
  (MADDPG's reference code); soft target updates with tau = 0.01 (MADDPG's value) after each
  update;
- one update per agent every ``train_every`` = 10 environment steps (while the agent is not
  done and not isolated at that step) once its buffer holds ``learning_starts`` = 1000
  transitions (and a batch); batch 64 sampled uniformly from the agent's own buffer (capacity
  100 000) of its own views. MADDPG's reference code also updates only every 100 steps (with a
  batch of 1024); updating every step costs ~0.3 GFLOP per step with 4 agents and made a
  1000-step plume episode take ~10 s on 2 CPU cores, too slow for the main job. Every active
  step is stored, isolated or not (the view is then stale, which is what it has);
- weights as :func:`mbmarl.core.nets.init_mlp` (PyTorch-default uniform bounds).

The whole loop is compiled (:mod:`mbmarl.core.loop`: blocks of ``train_every`` steps, each followed
by the update); an episode stops after the segment of blocks in which every agent is done (no
steps, messages or updates after the end; the same result as running to ``max_steps``).
``init`` and ``run_chunk`` are pure, so ``jax.vmap`` over a leading seed axis of the carry, the
episode keys and the inputs trains several seeds (and several p) at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbmarl.algos import registry
from mbmarl.algos.maac_update import (  # noqa: F401 (the networks, here too)
    MAACCarry,
    MTransition,
    actor_forward,
    critic_forward,
    discrete_move,
    init_agents,
    make_diagnostics,
    make_losses,
    make_update,
    ou_step,
    rotate,
)
from mbmarl.algos.registry import Algorithm
from mbmarl.core import buffer as rb
from mbmarl.core import loop
from mbmarl.core.comm import CommState, comm_init, comm_step, isolated, selector_inputs
from mbmarl.core.rollout import Controller
from mbmarl.support.errors import require


@dataclass(frozen=True)
class MAACConfig:
    actor_hidden: tuple[int, ...] = (256,)
    critic_hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 1e-3
    critic_lr: float = 5e-3
    gamma: float = 0.99
    tau: float = 0.01
    ou_theta: float = 0.15
    ou_sigma: float = 0.2
    buffer_size: int = 100_000
    batch_size: int = 64
    learning_starts: int = 1_000
    train_every: int = 10  # environment steps between updates
    max_grad_norm: float = 0.5  # 0: no clipping

    def validate(self):
        checks = {
            "actor_hidden": len(self.actor_hidden) >= 1 and all(h >= 1 for h in self.actor_hidden),
            "critic_hidden": len(self.critic_hidden) >= 1
            and all(h >= 1 for h in self.critic_hidden),
            "actor_lr": self.actor_lr > 0,
            "critic_lr": self.critic_lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "tau": 0 < self.tau <= 1,
            "ou_theta": self.ou_theta >= 0,
            "ou_sigma": self.ou_sigma >= 0,
            "batch_size": self.batch_size >= 1,
            "buffer_size": self.buffer_size >= self.batch_size,
            "learning_starts": self.learning_starts >= 0,
            "train_every": self.train_every >= 1,
            "max_grad_norm": self.max_grad_norm >= 0,
        }
        require(checks, "MAAC", obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(),
                     "MAAC (actor_hidden, critic_hidden, buffer_size, batch_size)")

    def memory_bytes(self, obs_dim=None, num_actions=None, agents=1, **_) -> float:
        """Per agent: actor and critic (with targets and Adam states), one update's
        activations and a replay buffer of joint transitions."""
        from mbmarl.settings import limits

        n = agents
        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        actor = [d, *self.actor_hidden, a]
        critic = [n * (d + a), *self.critic_hidden, 1]
        per_agent = (limits.mlp_bytes(actor) + limits.mlp_bytes(critic)
                     + limits.batch_bytes(self.batch_size, actor + critic)
                     + limits.buffer_bytes(self.buffer_size, 2 * n * d + n * a + 2))
        return float(n) * per_agent


# ---------------------------------------------------------------------------------------------
# Training


class EpisodeState(NamedTuple):
    comm: CommState
    last_act: jax.Array  # [receiver, sender, A] last received actions
    noise: jax.Array  # [n, A] Ornstein-Uhlenbeck state
    sent: jax.Array  # [n, A] the action vectors of the current step
    active: jax.Array  # [n] active before the last step


def make_maac(env, env_params, cfg: MAACConfig | None = None):
    """Return ``(init(key, inputs) -> carry, run_chunk(carry, keys [C], inputs) -> (carry,
    metrics))`` with ``inputs = RunInputs(comm_loss=p)``, the probability that each directed message
    is lost (0: perfect communication), a traced value: one compiled loop serves every p.
    ``metrics``: :func:`mbmarl.core.metrics.episode_metrics` of each episode, stacked (leading
    C)."""
    cfg = cfg or MAACConfig()
    cfg.validate()
    n, d, a = env.num_agents, env.obs_dim, env.num_actions
    steps = int(env.max_steps)
    actor_opt = loop.make_optimizer(cfg.actor_lr, cfg.max_grad_norm)
    critic_opt = loop.make_optimizer(cfg.critic_lr, cfg.max_grad_norm)
    update = make_update(env, cfg, actor_opt, critic_opt)
    diagnostics = make_diagnostics(env, cfg)
    warm = max(cfg.learning_starts, cfg.batch_size)

    def init(key, inputs=None):
        actor, critic = init_agents(key, env, cfg)
        example = MTransition(
            jnp.zeros(n * d), jnp.zeros(n * a), jnp.zeros(()), jnp.zeros(n * d), jnp.zeros((), bool)
        )
        return MAACCarry(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=jax.vmap(actor_opt.init)(actor),
            critic_opt=jax.vmap(critic_opt.init)(critic),
            buf=rb.init_per_agent(example, cfg.buffer_size, n),
            updates=jnp.zeros(n, jnp.int32),
        )

    def hooks(p):
        def begin(key, carry, obs):
            zeros = jnp.zeros((n, a))
            return EpisodeState(
                comm_init(obs), jnp.zeros((n, n, a)), zeros, zeros, jnp.zeros(n, bool)
            )

        def act(key, carry, ep, obs):
            out = jax.vmap(actor_forward)(carry.actor, obs)
            noise = ou_step(key, ep.noise, cfg.ou_theta, cfg.ou_sigma)
            sent = jnp.clip(out + noise, -1.0, 1.0)
            return discrete_move(out, noise), ep._replace(noise=noise, sent=sent)

        def learn(key, carry, ep, s: loop.Step):
            cs_next = comm_step(key, ep.comm, s.next_obs, p)
            last_act = jnp.where(cs_next.received[..., None], ep.sent[None], ep.last_act)
            tr = MTransition(
                states=selector_inputs(ep.comm),
                actions=rotate(last_act),
                reward=s.rewards,
                next_states=selector_inputs(cs_next),
                terminal=s.info["reached"] | s.info["failed"],
            )
            carry = carry._replace(buf=rb.add_per_agent(carry.buf, tr, s.active))
            return carry, ep._replace(comm=cs_next, last_act=last_act, active=s.active), None

        def after_block(key, carry, ep):
            """One update per agent still active and not isolated at the block's last step."""
            do = ep.active & ~isolated(ep.comm) & (carry.buf.size >= warm)
            batch = rb.sample_per_agent(carry.buf, key, cfg.batch_size)
            return jax.lax.cond(do.any(), lambda c: update(c, batch, do), lambda c: c, carry)

        def end(key, carry, ep, outs, state):
            got = diagnostics(carry, rb.sample_per_agent(carry.buf, key, cfg.batch_size))
            return carry, rb.mean_over_ready(carry.buf, cfg.batch_size, got)

        return loop.Hooks(begin, act, learn, after_block=after_block, end=end)

    return init, loop.stopping_chunks(env, env_params, lambda inputs: hooks(inputs.loss()),
                                      steps, block=cfg.train_every)


def controller(actor) -> Controller:
    """Greedy evaluation: each agent moves ``argmax`` of its own actor output (no noise)."""

    def init(key, obs):
        return None

    def act(key, cstate, obs):
        out = jax.vmap(actor_forward)(actor, obs)
        return discrete_move(out, 0.0), cstate

    return Controller(init, act)


ALGORITHMS = [
    Algorithm(
        name=registry.MAAC,
        bundle="actor",  # mbmarl.deploy.actor_runtime flies each agent's network in numpy
        summary="multi-agent actor-critic (MADDPG) whose updates need messages",
        config=MAACConfig,
        needs=frozenset({"comm"}),
        make_trainer=make_maac,
        params=lambda carry: carry.actor,
        controller=lambda params, inputs, cfg, env: controller(params),
        default=False,  # minutes of training on the default job: it is in --preset table
    )
]
