"""Phase 1, data collection (Sect. II-A): an epsilon-greedy DQN that learns while it collects.

All agents share one Q-network acting on each agent's own observation (parameter sharing, so the
collector is as cheap for 6 agents as for 1); every agent's transitions enter one replay buffer
and the dataset. A target network T is loaded from Q every ``target_every`` updates; the loss is
1/2 (q - (r + gamma y))^2 with y = max_a' T(s', a') (the shared core in :mod:`mbmarl.core.qlearn`).

Choices the paper leaves open: epsilon decays linearly from ``eps_start`` to ``eps_end`` over
``eps_decay_frac`` of all collection steps; one gradient step per environment step once the
buffer holds ``learning_starts`` transitions; buffer capacity ``buffer_size``; batch 64.
``policy="random"`` collects with uniform random actions and no learning.

The whole loop is compiled (the episode scan and chunked driver of :mod:`mbmarl.core.loop`, vmapped
over seeds); Python only runs between chunks (progress display). Seed s draws from its own
collection stream, ``phase_key(s, "collect")``.
"""

from __future__ import annotations

from dataclasses import asdict
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.algos.dqn_config import DQNConfig
from mbmarl.artifacts.data import Dataset, sort_rows
from mbmarl.core import buffer as rb
from mbmarl.core import loop
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.core.qlearn import QState, Transition, init_qstate, q_update


class CollectCarry(NamedTuple):
    qs: QState
    buf: rb.Buffer
    t: jax.Array  # global environment step


def epsilon(cfg: DQNConfig, t, total_steps):
    frac = jnp.clip(t / (cfg.eps_decay_frac * total_steps), 0.0, 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def make_collect(env, params, cfg: DQNConfig):
    """Return (init(key, _) -> carry, run_chunk(carry, keys [C], _) -> (carry, (rows, summary)))."""
    cfg.validate()
    optimizer = optax.adam(cfg.lr)
    n, steps = env.num_agents, int(env.max_steps)
    total = cfg.episodes * steps
    learn = cfg.policy == "dqn"
    warm = max(cfg.learning_starts, cfg.batch_size)

    def init(key, _inputs=None):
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

    def act(key, carry, ep, obs):
        if learn:
            eps = epsilon(cfg, carry.t, total)
            return loop.epsilon_greedy(key, apply_mlp(carry.qs.params, obs), eps), ep
        return jax.random.randint(key, (n,), 0, env.num_actions).astype(jnp.int32), ep

    def learn_step(key, carry, ep, s: loop.Step):
        terminal = s.info["reached"] | s.info["failed"]
        qs, buf = carry.qs, carry.buf
        if learn:
            buf = rb.add(
                buf, Transition(s.obs, s.actions, s.rewards, s.next_obs, terminal), s.active
            )
            batch = rb.sample(buf, key, cfg.batch_size)
            new_qs = q_update(qs, batch, optimizer, gamma=cfg.gamma, target_every=cfg.target_every)[
                0
            ]
            qs = loop.masked(buf.size >= warm, new_qs, qs)
        row = {
            "obs": s.obs,
            "actions": s.actions,
            "rewards": s.rewards,
            "next_obs": s.next_obs,
            "terminals": terminal,
            "truncations": s.info["truncated"] & s.active & ~terminal,
            "active": s.active,
        }
        return CollectCarry(qs, buf, carry.t + 1), ep, row

    hooks = loop.Hooks(begin=lambda key, carry, obs: (), act=act, learn=learn_step)

    def episode(carry, key, _inputs):
        carry, _, rows, state, total_r = loop.run_episode(env, params, hooks, carry, key, steps)
        return carry, (rows, {"returns": total_r, "steps": state.steps, "success": state.success})

    return init, loop.episode_chunks(episode)


def collect(env, cfg: DQNConfig | None = None, seed: int = 0, progress=None):
    """Run phase 1 for one seed; returns (Dataset, final Q-network params).

    ``progress(done_episodes, total, summary)`` is called between compiled chunks."""
    ((ds, q),) = collect_seeds(env, cfg, [seed], progress)
    return ds, q


def collect_seeds(env, cfg: DQNConfig | None = None, seeds=(0,), progress=None):
    """Phase 1 for several seeds in one compiled loop: ``[(Dataset, Q params)]`` per seed."""
    cfg = cfg or DQNConfig()
    init, run_chunk = _cached_collect(env, cfg)
    keys = jnp.stack([loop.phase_key(s, "collect") for s in seeds])

    def keep(out, start):
        rows, summ = out
        return [_flatten_rows(loop.unstack(rows, i), start) for i in range(len(seeds))], summ

    def report(done, total, out):
        if progress:
            progress(done, total, loop.unstack(out[1], 0))

    carry, parts = loop.drive(
        init, run_chunk, keys, cfg.episodes, cfg.chunk, keep=keep, progress=report
    )
    summ = loop.join([p[1] for p in parts])
    out = []
    for i, s in enumerate(seeds):
        arrays = {k: np.concatenate([p[0][i][k] for p in parts]) for k in parts[0][0][i]}
        ds = _dataset(env, cfg, s, sort_rows(arrays), loop.unstack(summ, i))
        out.append((ds, loop.unstack(carry.qs.params, i)))
    return out


def _dataset(env, cfg: DQNConfig, seed: int, arrays: dict, ep: dict) -> Dataset:
    arrays["episode_returns"] = ep["returns"].astype(np.float32)
    arrays["episode_steps"] = ep["steps"].astype(np.int32)
    arrays["episode_success"] = ep["success"].astype(bool)
    arrays["episode_avg_reward"] = (
        ep["returns"].sum(1) / np.maximum(ep["steps"].sum(1), 1)
    ).astype(np.float32)
    spec = getattr(env, "spec", None)
    meta = {
        "env": env.describe(),
        "env_spec": spec.to_dict() if spec is not None else None,
        "num_actions": env.num_actions,
        "obs_scale": env.obs_scale().tolist(),
        "policy": cfg.policy,
        "collector": asdict(cfg),
        "seed": seed,
        "episodes": cfg.episodes,
        "agents": env.num_agents,
        "mean_return": float(ep["returns"].mean()),
    }
    return Dataset(arrays, meta)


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
