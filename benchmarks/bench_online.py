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


def bench_online(agents: int = 4, episodes: int = 2, field=None, behaviors: int = 3) -> dict:
    """Selector training (MBMARL online) throughput, with the pieces timed apart: the
    environment alone, behaviors acting (inference) and the full step with selector updates."""
    from mbmarl.algos.bcq import BCQConfig, bcq_act, init_bcq
    from mbmarl.algos.resn import replicate_with_noise
    from mbmarl.algos.selector import SelectorConfig, make_mbmarl
    from mbmarl.envs import PlumeEnv
    from mbmarl.errors import MbmarlError
    from mbmarl.fields import resolve_field

    if agents < 1 or episodes < 1:
        raise MbmarlError("--agents and --episodes must be >= 1")
    env = PlumeEnv(resolve_field(field), agents)
    params = env.default_params()
    steps = int(env.max_steps)
    net = init_bcq(
        jax.random.PRNGKey(0), env.obs_dim, env.num_actions, BCQConfig(), env.obs_scale()
    )
    beh = {"q": replicate_with_noise(jax.random.PRNGKey(1), net["q"], behaviors), "g": net["g"]}
    init, run_chunk = make_mbmarl(env, params, behaviors, 0.3, SelectorConfig())
    run_chunk = jax.jit(run_chunk)
    keys = jax.random.split(jax.random.PRNGKey(2), episodes)
    carry = init(jax.random.PRNGKey(3))
    jax.block_until_ready(run_chunk(carry, keys, beh))
    t0 = time.perf_counter()
    jax.block_until_ready(run_chunk(carry, keys, beh))
    full = time.perf_counter() - t0

    @jax.jit
    def inference(keys):
        def episode(_, key):
            obs, state = env.reset(key, params)

            def body(c, k):
                obs, state = c
                a = bcq_act(jax.tree_util.tree_map(lambda x: x[0], beh["q"]), beh["g"], obs, 0.3)
                obs, state, r, _, _ = env.step(k, state, a, params)
                return (obs, state), r.sum()

            return None, jax.lax.scan(body, (obs, state), jax.random.split(key, steps))[1].sum()

        return jax.lax.scan(episode, None, keys)[1]

    jax.block_until_ready(inference(keys))
    t0 = time.perf_counter()
    jax.block_until_ready(inference(keys))
    infer = time.perf_counter() - t0
    agent_steps = agents * steps * episodes
    return {
        "agent_steps_per_s": agent_steps / full,
        "env_steps_per_s": steps * episodes / full,
        "behavior_inference_agent_steps_per_s": agent_steps / infer,
        "selector_training_share": max(0.0, 1 - infer / full),
        "agents": agents,
        "episodes": episodes,
        "seconds": full,
        "backend": jax.default_backend(),
    }
