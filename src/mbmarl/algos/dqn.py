"""Phase 1, data collection (Sect. II-A): an epsilon-greedy DQN that learns while it collects.

All agents share one Q-network acting on each agent's own observation (parameter sharing, so the
collector is as cheap for 6 agents as for 1); every agent's transitions enter one replay buffer
and the dataset. A target network T is loaded from Q every ``target_every`` updates; the loss is
1/2 (q - (r + gamma y))^2 with y = max_a' T(s', a') (the shared core in :mod:`mbmarl.qlearn`).

Choices the paper leaves open: epsilon decays linearly from ``eps_start`` to ``eps_end`` over
``eps_decay_frac`` of all collection steps; one gradient step per environment step once the
buffer holds ``learning_starts`` transitions; buffer capacity ``buffer_size``; batch 64.
``policy="random"`` collects with uniform random actions and no learning.

The whole loop is compiled: one ``lax.scan`` over the steps of an episode nested in a scan over
a chunk of episodes; Python only runs between chunks (progress display).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl import buffer as rb
from mbmarl.data import Dataset, sort_rows
from mbmarl.errors import require
from mbmarl.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.qlearn import QState, Transition, init_qstate, q_update


@dataclass(frozen=True)
class DQNConfig:
    episodes: int = 200
    policy: str = "dqn"  # or "random"
    hidden: tuple[int, ...] = (256,)
    lr: float = 1e-3
    gamma: float = 0.99
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_frac: float = 0.5
    buffer_size: int = 100_000
    batch_size: int = 64
    learning_starts: int = 1_000
    target_every: int = 100
    seed: int = 0
    chunk: int = 10  # episodes per compiled call

    def validate(self):
        checks = {
            "episodes": self.episodes >= 1,
            "policy": self.policy in ("dqn", "random"),
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "eps_start": 0 <= self.eps_start <= 1,
            "eps_end": 0 <= self.eps_end <= 1,
            "eps_decay_frac": 0 < self.eps_decay_frac <= 1,
            "buffer_size": self.buffer_size >= self.batch_size >= 1,
            "learning_starts": self.learning_starts >= 0,
            "target_every": self.target_every >= 1,
            "chunk": self.chunk >= 1,
            "hidden": len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
        }
        require(checks, "collection")


class CollectCarry(NamedTuple):
    qs: QState
    buf: rb.Buffer
    t: jax.Array  # global environment step


def epsilon(cfg: DQNConfig, t, total_steps):
    frac = jnp.clip(t / (cfg.eps_decay_frac * total_steps), 0.0, 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def epsilon_greedy(key, q_values, eps):
    k1, k2 = jax.random.split(key)
    n, a = q_values.shape
    explore = jax.random.uniform(k1, (n,)) < eps
    rand = jax.random.randint(k2, (n,), 0, a)
    return jnp.where(explore, rand, jnp.argmax(q_values, -1)).astype(jnp.int32)


def make_collect(env, params, cfg: DQNConfig):
    """Return (init(key) -> carry, run_chunk(carry, keys[chunk]) -> (carry, rows))."""
    cfg.validate()
    optimizer = optax.adam(cfg.lr)
    n, steps = env.num_agents, int(env.max_steps)
    total = cfg.episodes * steps
    learn = cfg.policy == "dqn"

    def init(key):
        q = init_mlp(key, mlp_sizes(env.obs_dim, cfg.hidden, env.num_actions), env.obs_scale())
        example = Transition(
            jnp.zeros(env.obs_dim),
            jnp.zeros((), jnp.int32),
            jnp.zeros(()),
            jnp.zeros(env.obs_dim),
            jnp.zeros((), bool),
        )
        return CollectCarry(
            init_qstate(q, optimizer), rb.init(example, cfg.buffer_size), jnp.zeros((), jnp.int32)
        )

    def env_step(carry_ep, key):
        carry, obs, state = carry_ep
        k_act, k_env, k_sample = jax.random.split(key, 3)
        if learn:
            eps = epsilon(cfg, carry.t, total)
            actions = epsilon_greedy(k_act, apply_mlp(carry.qs.params, obs), eps)
        else:
            actions = jax.random.randint(k_act, (n,), 0, env.num_actions).astype(jnp.int32)
        active = ~state.done
        next_obs, state, rewards, done, info = env.step(k_env, state, actions, params)
        terminal = info["reached"] | info["failed"]
        tr = Transition(obs, actions, rewards, next_obs, terminal)
        qs, buf = carry.qs, carry.buf
        if learn:
            buf = rb.add(buf, tr, active)
            batch = rb.sample(buf, k_sample, cfg.batch_size)

            def do_update(qs):
                return q_update(
                    qs, batch, optimizer, gamma=cfg.gamma, target_every=cfg.target_every
                )[0]

            qs = jax.lax.cond(
                buf.size >= max(cfg.learning_starts, cfg.batch_size), do_update, lambda qs: qs, qs
            )
        row = {
            "obs": obs,
            "actions": actions,
            "rewards": rewards,
            "next_obs": next_obs,
            "terminals": terminal,
            "truncations": info["truncated"] & active & ~terminal,
            "active": active,
        }
        return (CollectCarry(qs, buf, carry.t + 1), next_obs, state), row

    def episode(carry, key):
        k_reset, k_steps = jax.random.split(key)
        obs, state = env.reset(k_reset, params)
        (carry, _, state), rows = jax.lax.scan(
            env_step, (carry, obs, state), jax.random.split(k_steps, steps)
        )
        summary = {
            "returns": rows["rewards"].sum(0),
            "steps": state.steps,
            "success": state.success,
        }
        return carry, (rows, summary)

    @jax.jit
    def run_chunk(carry, keys):
        return jax.lax.scan(episode, carry, keys)

    return init, run_chunk


def collect(env, cfg: DQNConfig | None = None, params=None, progress=None, env_spec=None):
    """Run phase 1; returns (Dataset, final Q-network params).

    ``progress(done_episodes, total, summary)`` is called between compiled chunks."""
    cfg = cfg or DQNConfig()
    if params is None:  # seeds share one compiled loop: the seed only changes the keys
        init, run_chunk = _cached_collect(env, replace(cfg, seed=0))
        params = env.default_params()
    else:
        init, run_chunk = make_collect(env, params, cfg)
    k_init, k_run = jax.random.split(jax.random.PRNGKey(cfg.seed))
    carry = init(k_init)
    ep_keys = jax.random.split(k_run, cfg.episodes)
    parts, summaries = [], []
    for start in range(0, cfg.episodes, cfg.chunk):
        keys = ep_keys[start : start + cfg.chunk]
        carry, (rows, summ) = run_chunk(carry, keys)
        rows, summ = jax.device_get((rows, summ))
        parts.append(_flatten_rows(rows, start))
        summaries.append(summ)
        if progress:
            progress(start + len(keys), cfg.episodes, summ)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ep = {k: np.concatenate([s[k] for s in summaries]) for k in summaries[0]}
    arrays = sort_rows(arrays)
    arrays["episode_returns"] = ep["returns"].astype(np.float32)
    arrays["episode_steps"] = ep["steps"].astype(np.int32)
    arrays["episode_success"] = ep["success"].astype(bool)
    arrays["episode_avg_reward"] = (
        ep["returns"].sum(1) / np.maximum(ep["steps"].sum(1), 1)
    ).astype(np.float32)
    meta = {
        "env": env.describe(),
        "env_spec": env_spec,
        "num_actions": env.num_actions,
        "obs_scale": env.obs_scale().tolist(),
        "policy": cfg.policy,
        "collector": asdict(cfg),
        "seed": cfg.seed,
        "episodes": cfg.episodes,
        "agents": env.num_agents,
        "mean_return": float(ep["returns"].mean()),
    }
    return Dataset(arrays, meta), carry.qs.params


@lru_cache(maxsize=8)
def _cached_collect(env, cfg: DQNConfig):
    return make_collect(env, env.default_params(), cfg)


def _flatten_rows(rows, first_episode):
    """[C, T, n, ...] scan outputs -> rows of active agent-steps with their indices."""
    c, t, n = rows["actions"].shape
    active = rows["active"].reshape(-1)
    ep, step, agent = np.meshgrid(
        np.arange(c) + first_episode, np.arange(t), np.arange(n), indexing="ij"
    )
    out = {k: v.reshape(c * t * n, *v.shape[3:])[active] for k, v in rows.items() if k != "active"}
    out["episode"] = ep.reshape(-1)[active]
    out["step"] = step.reshape(-1)[active]
    out["agent"] = agent.reshape(-1)[active]
    return out
