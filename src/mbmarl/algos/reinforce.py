"""Baseline (i): decentralized REINFORCE (Sect. III "Comparison Plan", Williams 1992 [27]).

Every agent learns alone from its own experience and never communicates. All agents act in the
same environment episode, each with its OWN network (parameters stacked on a leading agent axis,
every per-agent computation vmapped over that axis).

Network (the paper: "one shared input layer with a hidden size of 256 followed by ReLU and two
output layers"): ``obs / obs_scale -> Linear(256) -> ReLU`` shared, then two linear heads:

- head 1, ``policy``: action logits, the softmax policy pi(a|s);
- head 2, ``value``: a scalar state-value baseline V(s). The paper does not say what the second
  output layer is; we read it as REINFORCE with a learned baseline (variance reduction), the
  usual reason a REINFORCE network has two heads.

Training (lr 0.001 with Adam, gamma 0.99 from the paper; the paper's "Horizon 1" does not apply
to a Monte-Carlo method). Choices the paper leaves open:

- actions are sampled from the softmax while training; :func:`controller` acts greedily (argmax
  of the logits) for evaluation;
- one Adam step per agent per episode, from that agent's own episode only: Monte-Carlo returns
  G_t = sum_k gamma^k r_{t+k} over the steps the agent was active (the environment freezes a
  done agent with reward 0, so the frozen steps add nothing to G and are masked out of the loss);
  an episode cut by the step limit is not bootstrapped (plain Monte-Carlo);
- loss = -mean_t(log pi(a_t|s_t) * A_t) + value_coef * mean_t((V(s_t) - G_t)^2)
  - entropy_coef * mean_t(H(pi(.|s_t))), means over the agent's active steps, with the
  advantage A_t = stop_gradient(G_t - V(s_t)). Returns and advantages are NOT normalized by
  default: with one episode per update, ``normalize_advantage=True`` (centre A and divide it by
  its standard deviation over the agent's active steps of that episode) throws away whether the
  whole episode was good or bad and amplifies noise in short episodes; on the 6 x 6 grid it made
  learning worse (avg reward falling instead of rising), so it is an option only. The value
  head regresses the raw returns (Adam makes the step size insensitive to the reward scale);
- value_coef 0.5, entropy_coef 0 (plain REINFORCE), no gradient clipping (``max_grad_norm`` 0;
  a positive value clips each agent's gradient by its global norm);
- weights as :func:`mbmarl.core.nets.init_mlp` (PyTorch-default uniform bounds), observations
  divided
  by ``env.obs_scale()`` (a fixed, untrained leaf ``scale`` of the parameters).

Registered as the algorithm ``reinforce`` (config section ``[reinforce]``). The whole loop is
compiled (:mod:`mbmarl.core.loop`, the update in the episode's end hook). ``init`` and ``run_chunk``
are pure, so ``jax.vmap`` over a leading seed axis trains several seeds at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.algos import registry
from mbmarl.algos.registry import Algorithm
from mbmarl.core import loop
from mbmarl.core.nets import init_mlp
from mbmarl.core.rollout import Controller
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import require


@dataclass(frozen=True)
class ReinforceConfig:
    hidden: int = 256  # the shared input layer
    lr: float = 1e-3
    gamma: float = 0.99
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    normalize_advantage: bool = False
    max_grad_norm: float = 0.0  # 0: no clipping

    def validate(self):
        checks = {
            "hidden": int(self.hidden) >= 1,
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "value_coef": self.value_coef >= 0,
            "entropy_coef": self.entropy_coef >= 0,
            "max_grad_norm": self.max_grad_norm >= 0,
        }
        require(checks, "REINFORCE", obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), "REINFORCE (hidden)")

    def memory_bytes(self, obs_dim=None, num_actions=None, agents=1, steps=MAX_STEPS, **_) -> float:
        """Per agent: the network (with Adam states) and an episode's activations."""
        from mbmarl.settings import limits

        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        h = int(self.hidden)
        net = limits.mlp_bytes([d, h], 3) + limits.mlp_bytes([h, a + 1], 3)
        return float(agents) * (net + limits.batch_bytes(steps, [d, h, a + 1]))


class ReinforceCarry(NamedTuple):
    params: dict  # per-agent network, leaves with a leading agent axis [n, ...]
    opt_state: object  # per-agent Adam state, leading agent axis
    episodes: jax.Array  # [] int32, episodes trained on


# ---------------------------------------------------------------------------------------------
# The network: one shared layer, two heads


def init_net(key, obs_dim: int, num_actions: int, hidden: int = 256, scale=None) -> dict:
    """``{"scale": [D], "shared": {w [D, H], b}, "policy": {w [H, A], b},
    "value": {w [H, 1], b}}``: one shared layer, two heads."""
    k_shared, k_pi, k_v = jax.random.split(key, 3)
    shared = init_mlp(k_shared, [obs_dim, hidden], scale)
    return {
        "scale": shared["scale"],
        "shared": shared["layers"][0],
        "policy": init_mlp(k_pi, [hidden, num_actions])["layers"][0],
        "value": init_mlp(k_v, [hidden, 1])["layers"][0],
    }


def apply_net(params: dict, obs):
    """``obs [..., D] -> (logits [..., A], value [...])`` for one agent's network."""
    x = obs / jax.lax.stop_gradient(params["scale"])
    h = jax.nn.relu(x @ params["shared"]["w"] + params["shared"]["b"])
    logits = h @ params["policy"]["w"] + params["policy"]["b"]
    value = (h @ params["value"]["w"] + params["value"]["b"])[..., 0]
    return logits, value


def init_agents(key, env, cfg: ReinforceConfig) -> dict:
    """One independent network per agent, stacked on a leading agent axis."""
    keys = jax.random.split(key, env.num_agents)
    scale = np.asarray(env.obs_scale(), np.float32)
    return jax.vmap(lambda k: init_net(k, env.obs_dim, env.num_actions, int(cfg.hidden), scale))(
        keys
    )


# ---------------------------------------------------------------------------------------------
# The loss


def discounted_returns(rewards, gamma):
    """``G_t = r_t + gamma G_{t+1}`` along the leading (time) axis, ``G_T = 0``."""

    def back(g, r):
        g = r + gamma * g
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros_like(rewards[0]), rewards, reverse=True)
    return g


def reinforce_loss(params, obs, actions, rewards, mask, cfg: ReinforceConfig):
    """One agent's episode: ``obs [T, D]``, ``actions [T]``, ``rewards [T]``, ``mask [T]`` (True
    where the agent was active). Returns ``(loss, aux)``."""
    m = mask.astype(jnp.float32)
    count = jnp.maximum(m.sum(), 1.0)
    returns = discounted_returns(rewards * m, cfg.gamma)
    logits, value = apply_net(params, obs)
    logp_all = jax.nn.log_softmax(logits)
    logp = jnp.take_along_axis(logp_all, actions[:, None].astype(jnp.int32), axis=-1)[:, 0]
    adv = jax.lax.stop_gradient(returns - value)
    if cfg.normalize_advantage:
        mean = (adv * m).sum() / count
        std = jnp.sqrt((((adv - mean) * m) ** 2).sum() / count)
        adv = (adv - mean) / (std + 1e-8)
    pg = -(m * logp * adv).sum() / count
    v_loss = (m * (value - returns) ** 2).sum() / count
    entropy = -(m * (jnp.exp(logp_all) * logp_all).sum(-1)).sum() / count
    loss = pg + cfg.value_coef * v_loss - cfg.entropy_coef * entropy
    return loss, {"pg": pg, "value_loss": v_loss, "entropy": entropy}


def update_agents(params, opt_state, optimizer, obs, actions, rewards, mask, cfg):
    """One Adam step per agent from its own episode; data with a leading agent axis."""

    def one(p, s, o, a, r, mk):
        grads, aux = jax.grad(reinforce_loss, has_aux=True)(p, o, a, r, mk, cfg)
        updates, s = optimizer.update(grads, s, p)
        return optax.apply_updates(p, updates), s, aux

    return jax.vmap(one)(params, opt_state, obs, actions, rewards, mask)


# ---------------------------------------------------------------------------------------------
# Training


def make_reinforce(env, env_params, cfg: ReinforceConfig | None = None):
    """Return ``(init(key, _) -> carry, run_chunk(carry, episode_keys [C], _) -> (carry,
    metrics))``; ``metrics``: :func:`mbmarl.core.metrics.episode_metrics` of each episode."""
    cfg = cfg or ReinforceConfig()
    cfg.validate()
    optimizer = loop.make_optimizer(cfg.lr, cfg.max_grad_norm)
    steps = int(env.max_steps)

    def init(key, inputs=None):
        params = init_agents(key, env, cfg)
        return ReinforceCarry(params, jax.vmap(optimizer.init)(params), jnp.zeros((), jnp.int32))

    def act(key, carry, ep, obs):
        logits, _ = jax.vmap(apply_net)(carry.params, obs)
        return jax.random.categorical(key, logits).astype(jnp.int32), ep

    def learn(key, carry, ep, s: loop.Step):
        return carry, ep, (s.obs, s.actions, s.rewards, s.active)

    def end(key, carry, ep, outs, state):
        agent_major = lambda x: jnp.swapaxes(x, 0, 1)  # [T, n, ...] -> [n, T, ...]
        params, opt_state, aux = update_agents(
            carry.params, carry.opt_state, optimizer, *map(agent_major, outs), cfg
        )
        # the terms of this episode's update, averaged over the agents (TensorBoard's losses/)
        losses = {"policy_loss": aux["pg"], "value_loss": aux["value_loss"],
                  "entropy": aux["entropy"]}
        return (ReinforceCarry(params, opt_state, carry.episodes + 1),
                {k: v.mean() for k, v in losses.items()})

    hooks = loop.Hooks(begin=lambda key, carry, obs: (), act=act, learn=learn, end=end)
    # no steps after the end; the masked loss ignores the zero rows of the steps not run
    return init, loop.stopping_chunks(env, env_params, lambda inputs: hooks, steps)


def controller(params) -> Controller:
    """Greedy evaluation: each agent takes the argmax of its own policy logits."""

    def init(key, obs):
        return None

    def act(key, cstate, obs):
        logits, _ = jax.vmap(apply_net)(params, obs)
        return jnp.argmax(logits, -1).astype(jnp.int32), cstate

    return Controller(init, act)


ALGORITHMS = [
    Algorithm(
        name=registry.REINFORCE,
        bundle="actor",  # mbmarl.deploy.actor_runtime flies each agent's network in numpy
        summary="decentralized REINFORCE with a value baseline, no communication",
        config=ReinforceConfig,
        make_trainer=make_reinforce,
        params=lambda carry: carry.params,
        controller=lambda params, inputs, cfg, env: controller(params),
        default=False,  # minutes of training on the default job: it is in --preset table
    )
]
