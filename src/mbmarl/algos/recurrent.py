"""A searcher with memory (ours, issue 22): a GRU policy trained by recurrent PPO.

Every learned controller of the paper is memoryless: its input is the current position and
reading, so on a plume it was not trained on it loops. This policy carries a GRU state over the
episode, fed with the agent's observation (position and reading, divided by ``obs_scale``) and
its last action, so it can remember where the reading rose and where it fell. One network
serves every agent (each with its own state): a policy meant to be moved to other plumes and
other agent counts should not depend on which agent it is. No messages: it is decentralized.

Training (PPO, Schulman et al. 2017, with the recurrence of the PureJaxRL recurrent examples):
after each episode every agent's sequence is replayed through the GRU from a zero state, GAE(γ,
λ) advantages over the steps the agent was active (normalized over them), then ``epochs``
full-batch Adam steps on the clipped objective plus value loss minus entropy bonus; an episode
cut by the step limit is not bootstrapped. The whole loop is compiled (the update is the
episode's end hook) and vmaps over seeds. ``controller`` acts greedily (argmax), its GRU state
carried in the controller state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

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

REWARDS = ("env", "search")
FOUND, STEP_COST = 100.0, 1.0  # the "search" reward


def search_reward(s: loop.Step):
    """+FOUND on the step an agent reaches the source, -STEP_COST for every step it is active."""
    return FOUND * s.info["reached"].astype(jnp.float32) - STEP_COST * s.active


@dataclass(frozen=True)
class RecurrentConfig:
    section: ClassVar[str] = registry.RECURRENT  # what its errors name
    hidden: int = 64  # the input layer and the GRU state
    lr: float = 1e-3  # the paper's learning rate for its networks; 3e-4 learned too slowly here
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    epochs: int = 4  # Adam steps per episode on the clipped objective
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    max_grad_norm: float = 0.5
    # rewards are multiplied by this before the returns: the plume pays +-5 a step and -100 at a
    # wall, and value targets in the thousands swamp the clipped gradient
    reward_scale: float = 0.001  # chosen on tuning seed 390 (1, 0.01, 0.001), see PLAN.md
    # what the policy is trained to maximize: "env", the environment's reward (the paper's:
    # +-5 as the reading rises or not, which pays gradient following); "search", +100 on
    # reaching the source and -1 a step, the time to the source that evaluation judges
    reward: str = "env"

    def validate(self):
        checks = {
            "hidden": int(self.hidden) >= 1,
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "gae_lambda": 0 <= self.gae_lambda <= 1,
            "clip": self.clip > 0,
            "epochs": int(self.epochs) >= 1,
            "value_coef": self.value_coef >= 0,
            "entropy_coef": self.entropy_coef >= 0,
            "max_grad_norm": self.max_grad_norm >= 0,
            "reward_scale": self.reward_scale > 0,
            "reward": self.reward in REWARDS,
        }
        require(checks, self.section, obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), f"{self.section} (hidden)")

    def memory_bytes(self, obs_dim=None, num_actions=None, agents=1, steps=MAX_STEPS, **_) -> float:
        """The network (with Adam states) and an episode's activations, kept for the update."""
        from mbmarl.settings import limits

        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        h = int(self.hidden)
        net = 3 * 4.0 * ((d + a) * h + 6 * h * h + h * (a + 1))
        return net + float(agents) * steps * 4.0 * (8 * h + d + a + 8)


class Encoder(NamedTuple):
    """What the policy sees of each agent's observation: ``init(key, obs [n, D]) -> estate``,
    ``step(key, estate, obs, p) -> (estate, features [n, dim])`` with ``p`` the link's
    message-loss probability (a belief fuses the readings that arrive). The plain recurrent
    policy sees the observation itself; :mod:`mbmarl.algos.belief_input` a belief."""

    dim: int
    scale: Any  # [dim] the features are divided by it
    init: Callable
    step: Callable


def observation_encoder(env) -> Encoder:
    return Encoder(env.obs_dim, np.asarray(env.obs_scale(), np.float32),
                   lambda key, obs: (), lambda key, s, obs, p: (s, obs))


class RecurrentCarry(NamedTuple):
    params: dict  # one network for every agent
    opt_state: object
    episodes: jax.Array  # [] int32


# ---------------------------------------------------------------------------------------------
# The network: input layer, GRU cell, two heads


def init_net(key, obs_dim: int, num_actions: int, hidden: int = 64, scale=None) -> dict:
    k_in, k_gru, k_pi, k_v = jax.random.split(key, 4)
    inp = init_mlp(k_in, [obs_dim + num_actions, hidden])
    bound = 1.0 / np.sqrt(hidden)
    gru = {name: jax.random.uniform(k, shape, jnp.float32, -bound, bound)
           for (name, shape), k in zip(
               [("w", (hidden, 3 * hidden)), ("u", (hidden, 3 * hidden)), ("b", (3 * hidden,))],
               jax.random.split(k_gru, 3), strict=True)}
    return {
        "scale": jnp.asarray(np.ones(obs_dim) if scale is None else scale, jnp.float32),
        "inp": inp["layers"][0],
        "gru": gru,
        "pi": init_mlp(k_pi, [hidden, num_actions])["layers"][0],
        "v": init_mlp(k_v, [hidden, 1])["layers"][0],
    }


def gru_step(params: dict, h, obs, prev_action):
    """``(h [..., H], obs [..., D], prev_action [...]) -> (h', logits [..., A], value [...])``."""
    num_actions = params["pi"]["w"].shape[1]
    x = jnp.concatenate([obs / jax.lax.stop_gradient(params["scale"]),
                         jax.nn.one_hot(prev_action, num_actions)], axis=-1)
    x = jax.nn.relu(x @ params["inp"]["w"] + params["inp"]["b"])
    g = params["gru"]
    xs, hs = jnp.split(x @ g["w"] + g["b"], 3, axis=-1), jnp.split(h @ g["u"], 3, axis=-1)
    z = jax.nn.sigmoid(xs[0] + hs[0])
    r = jax.nn.sigmoid(xs[1] + hs[1])
    cand = jnp.tanh(xs[2] + r * hs[2])
    h = (1 - z) * h + z * cand
    logits = h @ params["pi"]["w"] + params["pi"]["b"]
    value = (h @ params["v"]["w"] + params["v"]["b"])[..., 0]
    return h, logits, value


def initial_memory(params: dict, batch: int):
    """``(h [batch, H], prev_action [batch])`` at an episode's start: zeros, and an action id
    of ``num_actions`` (one-hot of nothing) as "no action yet"."""
    hidden, num_actions = params["gru"]["u"].shape[0], params["pi"]["w"].shape[1]
    return jnp.zeros((batch, hidden), jnp.float32), jnp.full(batch, num_actions, jnp.int32)


def replay(params: dict, obs, prev_actions):
    """The whole episode again from a zero state: ``obs [T, n, D]``, ``prev_actions [T, n]``
    -> ``(logits [T, n, A], values [T, n])``."""
    h0, _ = initial_memory(params, obs.shape[1])

    def one(h, x):
        h, logits, value = gru_step(params, h, *x)
        return h, (logits, value)

    return jax.lax.scan(one, h0, (obs, prev_actions))[1]


# ---------------------------------------------------------------------------------------------
# The loss


def gae(rewards, values, mask, gamma, lam):
    """Advantages over the steps an agent was active (``[T, n]``); no bootstrap at the end."""

    def back(carry, x):
        adv_next, v_next = carry
        r, v, m = x
        delta = r + gamma * v_next * m - v
        adv = (delta + gamma * lam * adv_next) * m
        return (adv, v * m), adv

    zeros = jnp.zeros_like(rewards[0])
    _, adv = jax.lax.scan(back, (zeros, zeros), (rewards, values, mask), reverse=True)
    return adv


def ppo_loss(params, batch, cfg: RecurrentConfig):
    obs, prev_a, actions, old_logp, adv, returns, m = batch
    logits, values = replay(params, obs, prev_a)
    logp_all = jax.nn.log_softmax(logits)
    logp = jnp.take_along_axis(logp_all, actions[..., None], axis=-1)[..., 0]
    count = jnp.maximum(m.sum(), 1.0)
    ratio = jnp.exp(logp - old_logp)
    clipped = jnp.clip(ratio, 1 - cfg.clip, 1 + cfg.clip)
    pg = -(jnp.minimum(ratio * adv, clipped * adv) * m).sum() / count
    v_loss = ((values - returns) ** 2 * m).sum() / count
    entropy = -((jnp.exp(logp_all) * logp_all).sum(-1) * m).sum() / count
    loss = pg + cfg.value_coef * v_loss - cfg.entropy_coef * entropy
    return loss, {"policy_loss": pg, "value_loss": v_loss, "entropy": entropy}


# ---------------------------------------------------------------------------------------------
# Training


def make_recurrent(env, env_params, cfg: RecurrentConfig | None = None,
                   encoder: Encoder | None = None):
    """``(init(key, inputs) -> carry, run_chunk(carry, keys [C], inputs) -> (carry, metrics))``;
    the policy sees ``encoder``'s features (default: the observation)."""
    cfg = cfg or RecurrentConfig()
    cfg.validate()
    enc = encoder or observation_encoder(env)
    optimizer = loop.make_optimizer(cfg.lr, cfg.max_grad_norm)
    steps, n = int(env.max_steps), env.num_agents

    def init(key, inputs=None):
        params = init_net(key, enc.dim, env.num_actions, int(cfg.hidden), enc.scale)
        return RecurrentCarry(params, optimizer.init(params), jnp.zeros((), jnp.int32))

    def hooks_for(inputs):
        p = inputs.loss() if inputs is not None else 1.0

        def begin(key, carry, obs):
            return (enc.init(key, obs), *initial_memory(carry.params, n))

        def act(key, carry, ep, obs):
            k_enc, k_act = jax.random.split(key)
            es, h, prev = ep
            es, x = enc.step(k_enc, es, obs, p)
            h, logits, value = gru_step(carry.params, h, x, prev)
            a = jax.random.categorical(k_act, logits).astype(jnp.int32)
            logp = jnp.take_along_axis(jax.nn.log_softmax(logits), a[:, None], axis=-1)[:, 0]
            return a, (es, h, a, x, prev, logp, value)

        def learn(key, carry, ep, s: loop.Step):
            es, h, a, x, prev, logp, value = ep
            r = search_reward(s) if cfg.reward == "search" else s.rewards
            return carry, (es, h, a), (x, prev, s.actions, logp, value, r, s.active)

        return loop.Hooks(begin=begin, act=act, learn=learn, end=end)

    def end(key, carry, ep, outs, state):
        obs, prev, actions, old_logp, values, rewards, active = outs
        m = active.astype(jnp.float32)
        adv = gae(rewards * cfg.reward_scale * m, values, m, cfg.gamma, cfg.gae_lambda)
        returns = adv + values
        count = jnp.maximum(m.sum(), 1.0)
        mean = (adv * m).sum() / count
        std = jnp.sqrt((((adv - mean) * m) ** 2).sum() / count)
        batch = (obs, prev, actions, old_logp, (adv - mean) / (std + 1e-8) * m, returns, m)

        def epoch(c, _):
            params, opt_state = c
            grads, aux = jax.grad(ppo_loss, has_aux=True)(params, batch, cfg)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), aux

        (params, opt_state), aux = jax.lax.scan(epoch, (carry.params, carry.opt_state), None,
                                                length=int(cfg.epochs))
        losses = jax.tree_util.tree_map(lambda x: x[-1], aux)
        return RecurrentCarry(params, opt_state, carry.episodes + 1), losses

    # no steps after the end: the rows of the segments never run are zeros, inactive, so
    # masked out of the loss, and the replay is causal, so they change no earlier step
    return init, loop.stopping_chunks(env, env_params, hooks_for, steps)


def controller(params, encoder: Encoder | None = None, p: float = 1.0) -> Controller:
    """Greedy: each agent takes the argmax of the policy, its GRU state carried over steps
    (and the encoder's state, which fuses what arrives over a link losing ``p`` of messages)."""

    def init(key, obs):
        es = encoder.init(key, obs) if encoder else ()
        return (es, *initial_memory(params, obs.shape[0]))

    def act(key, cstate, obs):
        es, h, prev = cstate
        x = obs
        if encoder:
            es, x = encoder.step(key, es, obs, p)
        h, logits, _ = gru_step(params, h, x, prev)
        a = jnp.argmax(logits, -1).astype(jnp.int32)
        return a, (es, h, a)

    return Controller(init, act)


ALGORITHMS = [
    Algorithm(
        name=registry.RECURRENT,
        bundle="policy",
        summary="ours: a GRU policy with memory of readings and moves (recurrent PPO), one "
                "network for every agent",
        config=RecurrentConfig,
        make_trainer=make_recurrent,
        params=lambda carry: carry.params,
        controller=lambda params, inputs, cfg, env: controller(params),
        default=False,  # ours, not a method of the paper
    )
]
