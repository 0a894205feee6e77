"""The shared multi-agent interface (mbmarl.envs.base), checked the same way on every env."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.envs import PlumeEnv
from mbmarl.envs.registry import ENV_NAMES, ENVS, env_spec, make_env
from mbmarl.fields import load_field

MAX_STEPS = 6
KEY = jax.random.PRNGKey(0)

# name -> (num_actions, obs_dim) from the environments' documented rules
SPECS = {
    "plume": (6, 4),  # 3D field: +-x, +-y, +-z
    "grid": (4, 3),  # right, left, down, up; obs (x, y, v)
    "two-region-blue": (4, 4),  # flat plume field: +-x, +-y
    "two-region-green": (4, 4),
    "plume-family": (6, 4),  # the plume's rules over a bank of 3D fields
    "source-tracking": (4, 4),  # OTTO's world in 2-D: -x, +x, -y, +y; obs (x, y, 0, hits)
    "source-tracking-1d": (2, 4),
    "source-tracking-3d": (6, 4),
}


class Case(NamedTuple):
    name: str
    env: Any
    params: Any
    step: Any  # jitted env.step
    reset: Any  # jitted env.reset


def _make_env(name, small_field, small_family, max_steps=MAX_STEPS):
    if name == "plume":  # the small field compiles faster than the default one
        return PlumeEnv(small_field, num_agents=3, max_steps=max_steps)
    agents = 1 if ENVS[name].single_agent else 3
    field = small_family if ENVS[name].family else None
    return make_env(env_spec(name, field, agents=agents, max_steps=max_steps))


def test_every_registered_env_has_documented_action_and_obs_sizes():
    assert set(SPECS) == set(ENV_NAMES)


@pytest.fixture(scope="module", params=list(ENV_NAMES))
def case(request, small_field, small_family) -> Case:
    env = _make_env(request.param, small_field, small_family)
    return Case(request.param, env, env.default_params(), jax.jit(env.step), jax.jit(env.reset))


def _actions(key, env, batch=()):
    return jax.random.randint(key, (*batch, env.num_agents), 0, env.num_actions)


def _assert_trees_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _assert_trees_close(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)


def _check_step_output(env, out):
    obs, state, rewards, dones, info = out
    n = env.num_agents
    assert obs.shape == (n, env.obs_dim) and obs.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(obs)))
    assert rewards.shape == (n,) and rewards.dtype == jnp.float32
    assert dones.shape == (n,) and dones.dtype == jnp.bool_
    assert {"success", "episode_done", "truncated"} <= set(info)
    assert info["success"].shape == (n,) and info["success"].dtype == jnp.bool_
    assert info["episode_done"].shape == () and info["episode_done"].dtype == jnp.bool_
    assert info["truncated"].shape == () and info["truncated"].dtype == jnp.bool_
    np.testing.assert_array_equal(np.asarray(state.done), np.asarray(dones))


# ---- the shared interface, parametrized over the environments ------------------------------


def test_declared_sizes(case):
    num_actions, obs_dim = SPECS[case.name]
    assert case.env.num_actions == num_actions
    assert case.env.obs_dim == obs_dim


def test_reset_shapes_and_dtypes(case):
    env = case.env
    n = env.num_agents
    obs, state = env.reset(KEY, case.params)
    assert obs.shape == (n, env.obs_dim) and obs.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(obs)))
    for arr, dtype in ((state.done, jnp.bool_), (state.success, jnp.bool_),
                       (state.steps, jnp.int32)):
        assert arr.shape == (n,) and arr.dtype == dtype
    assert not bool(state.done.any()) and not bool(state.success.any())
    assert int(state.steps.sum()) == 0 and int(state.t) == 0


def test_step_shapes_every_action(case):
    env = case.env
    n, a = env.num_agents, env.num_actions
    obs0, state = env.reset(KEY, case.params)
    moved = np.zeros(n, bool)
    for k in range(a):
        actions = (jnp.arange(n) + k) % a
        out = env.step(KEY, state, actions, case.params)
        _check_step_output(env, out)
        obs, new_state, rewards, _, _ = out
        assert int(new_state.t) == 1
        np.testing.assert_array_equal(np.asarray(new_state.steps), np.ones(n))
        # every reward rule of these envs gives an active agent a non-zero reward
        assert bool(jnp.all(rewards != 0))
        moved |= np.any(np.asarray(obs[:, :-1]) != np.asarray(obs0[:, :-1]), axis=1)
    assert moved.all(), "from every start some action must move the agent"


def test_jit_step_matches_eager(case):
    env = case.env
    _, s_eager = env.reset(KEY, case.params)
    _, s_jit = case.reset(KEY, case.params)
    _assert_trees_equal(s_eager, s_jit)
    for i in range(3):
        k = jax.random.PRNGKey(100 + i)
        acts = _actions(k, env)
        out_e = env.step(k, s_eager, acts, case.params)
        out_j = case.step(k, s_jit, acts, case.params)
        _assert_trees_close(out_e, out_j)
        s_eager, s_jit = out_e[1], out_j[1]


def test_vmap_parallel_episodes(case):
    env = case.env
    b, n = 8, env.num_agents
    keys = jax.random.split(jax.random.PRNGKey(1), b)
    obs, states = jax.vmap(env.reset, in_axes=(0, None))(keys, case.params)
    assert obs.shape == (b, n, env.obs_dim)
    assert len({np.asarray(o).tobytes() for o in obs}) > 1, "parallel episodes start alike"
    step_keys = jax.random.split(jax.random.PRNGKey(2), b)
    actions = _actions(jax.random.PRNGKey(3), env, (b,))
    out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(step_keys, states, actions, case.params)
    obs2, states2, rewards, dones, info = out
    assert obs2.shape == (b, n, env.obs_dim)
    assert rewards.shape == (b, n) and rewards.dtype == jnp.float32
    assert dones.shape == (b, n) and dones.dtype == jnp.bool_
    assert info["episode_done"].shape == (b,) and info["success"].shape == (b, n)
    for i in range(b):
        o_single, s_single = case.reset(keys[i], case.params)
        np.testing.assert_array_equal(np.asarray(o_single), np.asarray(obs[i]))
        single = case.step(step_keys[i], s_single, actions[i], case.params)
        _assert_trees_close(single, jax.tree_util.tree_map(lambda x, i=i: x[i], out))


def test_deterministic_for_same_key(case):
    env = case.env

    def episode(key):
        k_reset, k_run = jax.random.split(key)
        obs, state = case.reset(k_reset, case.params)
        trace = [obs]
        for k in jax.random.split(k_run, 4):
            obs, state, r, d, _ = case.step(k, state, _actions(k, env), case.params)
            trace += [obs, r, d]
        return trace

    _assert_trees_equal(episode(jax.random.PRNGKey(5)), episode(jax.random.PRNGKey(5)))
    starts = {np.asarray(case.reset(jax.random.PRNGKey(s), case.params)[0]).tobytes()
              for s in range(8)}
    assert len(starts) > 1, "different keys must give different starts"


def test_done_agents_stay_frozen_with_zero_reward(case):
    env = case.env
    n = env.num_agents
    obs0, state = case.reset(KEY, case.params)
    frozen = np.arange(n) % 2 == 0  # agent 0 (and every other one) is already done
    state = state._replace(done=jnp.asarray(frozen))
    for k in range(env.num_actions):
        actions = jnp.full(n, k, jnp.int32)
        obs, new, rewards, dones, info = case.step(KEY, state, actions, case.params)
        np.testing.assert_array_equal(np.asarray(obs)[frozen], np.asarray(obs0)[frozen])
        _assert_trees_equal(jax.tree_util.tree_map(lambda x: np.asarray(x)[frozen], new.agent),
                            jax.tree_util.tree_map(lambda x: np.asarray(x)[frozen], state.agent))
        assert np.all(np.asarray(rewards)[frozen] == 0.0)
        assert np.all(np.asarray(dones)[frozen])
        np.testing.assert_array_equal(np.asarray(new.steps), (~frozen).astype(int))
        assert np.all(np.asarray(rewards)[~frozen] != 0.0)
        assert not np.any(np.asarray(info["success"])[frozen])
        assert bool(info["episode_done"]) == bool(np.asarray(dones).all())


def test_all_done_at_max_steps(case):
    env = case.env
    n = env.num_agents
    _, state = case.reset(jax.random.PRNGKey(9), case.params)
    prev_done = np.zeros(n, bool)
    prev_success = np.zeros(n, bool)
    for t in range(1, MAX_STEPS + 1):
        k = jax.random.PRNGKey(10 + t)
        _, state, rewards, dones, info = case.step(k, state, _actions(k, env), case.params)
        dones, rewards = np.asarray(dones), np.asarray(rewards)
        assert int(state.t) == t
        assert bool(info["truncated"]) == (t >= MAX_STEPS)
        assert np.all(dones[prev_done]), "a done agent came back to life"
        assert np.all(rewards[prev_done] == 0.0)
        assert np.all(np.asarray(info["success"])[prev_success])
        assert bool(info["episode_done"]) == bool(dones.all())
        prev_done, prev_success = dones, np.asarray(info["success"])
    assert prev_done.all() and bool(info["episode_done"]) and bool(info["truncated"])
    assert int(state.steps.max()) <= MAX_STEPS


# ---- the plume env on other fields ----------------------------------------------------------


def _plume_smoke(fld, num_agents=4):
    """Reset and a jitted episode to max_steps; observations are real field points (relative)."""
    env = PlumeEnv(fld, num_agents=num_agents, max_steps=MAX_STEPS)
    params = env.default_params()
    step = jax.jit(env.step)
    obs, state = jax.jit(env.reset)(KEY, params)
    rel = fld.points - fld.lower
    for t in range(MAX_STEPS + 1):
        o = np.asarray(obs, np.float64)
        assert o.shape == (num_agents, 4)
        assert np.all(o[:, :3] >= -1e-6) and np.all(o[:, :3] <= fld.extent + 1e-4)
        # position (relative to the lower corner) is a field point, with that point's reading
        d = np.linalg.norm(rel[None] - o[:, None, :3], axis=2)
        nearest = d.argmin(axis=1)
        assert d.min(axis=1).max() < 1e-4 * max(1.0, float(fld.extent.max()))
        np.testing.assert_allclose(o[:, 3], fld.conc[nearest], rtol=1e-6, atol=1e-9)
        if t == MAX_STEPS:
            break
        k = jax.random.PRNGKey(t + 1)
        obs, state, rewards, dones, info = step(k, state, _actions(k, env), params)
        _check_step_output(env, (obs, state, rewards, dones, info))
    assert bool(info["episode_done"])
    return env


def test_plume_env_on_default_field(default_fld):
    env = _plume_smoke(default_fld)
    assert env.num_actions == 2 * len(default_fld.active_axes) == 6


def test_plume_env_on_user_csv_point_cloud(utm_cloud_csv):
    path, points, conc = utm_cloud_csv
    fld = load_field(path)
    np.testing.assert_allclose(fld.points, points, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fld.conc, conc, rtol=1e-12)
    assert fld.lower[0] > 4e5 and fld.lower[1] > 4e6  # offsets survived loading
    env = _plume_smoke(fld)
    assert env.num_actions == 6


def test_plume_env_on_flat_field(make_grid_field):
    fld = make_grid_field((12, 10, 1), spacing=2.0, offset=(300.0, 700.0, -15.0),
                          conc=lambda i, j, k: np.exp(-((i - 6.0) ** 2 + (j - 4.0) ** 2) / 8))
    assert np.all(fld.points[:, 2] == -15.0)
    env = _plume_smoke(fld)
    assert env.num_actions == 4
    moves = np.asarray(env.default_params().moves)
    assert moves.shape == (4, 3) and np.all(moves[:, 2] == 0.0)
