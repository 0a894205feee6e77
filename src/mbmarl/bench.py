"""Benchmarks behind ``mbmarl bench``: numbers measured after compilation."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np


def bench_env(agents: int = 4096, steps: int = 1000, repeats: int = 3, field=None) -> dict:
    """Plume env steps under ``lax.scan`` with ``agents`` agents on one field.

    Actions come from a table made before timing, so the number is the environment's own cost
    (gather, snap, reward), not the random number generator's."""
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import resolve_field

    env = PlumeEnv(resolve_field(field), agents, max_steps=10**9)
    params = env.default_params()
    actions = jax.random.randint(jax.random.PRNGKey(0), (steps, agents), 0, env.num_actions)
    key = jax.random.PRNGKey(1)

    @jax.jit
    def run(params, actions):
        _, state = env.reset(key, params)

        def body(carry, a):
            state, total = carry
            _, state, r, _, _ = env.step(key, state, a, params)
            return (state, total + r.sum()), None

        (state, total), _ = jax.lax.scan(body, (state, jnp.zeros(())), actions)
        return total, state.agent

    jax.block_until_ready(run(params, actions))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(params, actions))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "agent_steps_per_s": agents * steps / best,
        "agents": agents,
        "steps": steps,
        "seconds": best,
        "backend": jax.default_backend(),
        "points": int(params.conc.shape[0]),
        "repeats_s": np.round(times, 4).tolist(),
    }
