"""The grid environment against the real minigrid ``EmptyEnv(size=30)`` and its reward rules."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.envs import GridEnv
from mbmarl.support.errors import InputError

minigrid_envs = pytest.importorskip("minigrid.envs")
minigrid_constants = pytest.importorskip("minigrid.core.constants")

SIZE = 30
KEY = jax.random.PRNGKey(0)


@pytest.fixture(scope="module")
def minigrid_layout() -> np.ndarray:
    e = minigrid_envs.EmptyEnv(size=SIZE)
    e.reset(seed=0)
    assert (e.grid.width, e.grid.height) == (SIZE, SIZE)
    out = np.full((SIZE, SIZE), "?", dtype="<U1")
    for x in range(SIZE):
        for y in range(SIZE):
            cell = e.grid.get(x, y)
            out[x, y] = "." if cell is None else {"wall": "W", "goal": "G"}.get(cell.type, "?")
    return out


def test_layout_matches_minigrid(minigrid_layout):
    ours = GridEnv(size=SIZE).layout()
    assert ours.shape == (SIZE, SIZE)
    mismatch = np.argwhere(ours != minigrid_layout)
    assert len(mismatch) == 0, [(tuple(c), ours[tuple(c)], minigrid_layout[tuple(c)])
                                for c in mismatch[:10]]


def test_goal_param_is_the_layout_goal():
    env = GridEnv(size=SIZE)
    (gx, gy), = np.argwhere(env.layout() == "G")
    np.testing.assert_array_equal(np.asarray(env.default_params().goal), [gx, gy])


def _place(env, positions):
    params = env.default_params()
    _, state = env.reset(KEY, params)
    return params, state._replace(agent=jnp.asarray(positions, jnp.int32))


def test_action_directions_match_minigrid_vectors():
    # ours: right, left, down, up; minigrid's DIR_TO_VEC: right, down, left, up (y grows down)
    vec = minigrid_constants.DIR_TO_VEC
    expected = [vec[0], vec[2], vec[1], vec[3]]
    env = GridEnv(num_agents=4, size=SIZE)
    params, state = _place(env, [(5, 5)] * 4)
    obs, *_ = env.step(KEY, state, jnp.arange(4), params)
    np.testing.assert_array_equal(np.asarray(obs[:, :2]), np.array([(5, 5)] * 4) + expected)


def test_every_move_from_every_free_cell(minigrid_layout):
    """Moving into a minigrid wall: -10, done, position unchanged; otherwise 1/(d+1) at the new
    cell (Manhattan d to the goal), done only on the goal."""
    free = np.argwhere(minigrid_layout == ".")
    (goal,) = np.argwhere(minigrid_layout == "G")
    env = GridEnv(num_agents=len(free), size=SIZE)
    params, state = _place(env, free)
    step = jax.jit(env.step)
    vec = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
    n_out = 0
    for a in range(4):
        obs, new, rewards, dones, info = step(KEY, state, jnp.full(len(free), a), params)
        obs, rewards, dones = np.asarray(obs), np.asarray(rewards), np.asarray(dones)
        target = free + vec[a]
        into_wall = minigrid_layout[target[:, 0], target[:, 1]] == "W"
        n_out += into_wall.sum()
        d = np.abs(target - goal).sum(axis=1)
        np.testing.assert_array_equal(np.asarray(new.agent),
                                      np.where(into_wall[:, None], free, target))
        np.testing.assert_allclose(rewards, np.where(into_wall, -10.0, 1.0 / (d + 1.0)),
                                   rtol=1e-6)
        np.testing.assert_array_equal(dones, into_wall | (d == 0))
        np.testing.assert_array_equal(np.asarray(info["success"]), (d == 0) & ~into_wall)
        np.testing.assert_array_equal(np.asarray(info["failed"]), into_wall)
        v = 1.0 / (np.abs(np.asarray(new.agent) - goal).sum(axis=1) + 1.0)
        np.testing.assert_allclose(obs[:, 2], v, rtol=1e-6)
    # one border row per direction, less the goal's two wall sides (the goal is no start cell)
    assert n_out == 4 * (SIZE - 2) - 2


def test_reaching_the_goal_ends_that_agents_episode():
    env = GridEnv(num_agents=3, size=SIZE)
    params, state = _place(env, [(SIZE - 3, SIZE - 2), (SIZE - 2, SIZE - 3), (3, 3)])
    right, down = 0, 2
    obs, state, r, d, info = env.step(KEY, state, jnp.asarray([right, down, right]), params)
    np.testing.assert_allclose(np.asarray(r[:2]), [1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(d), [True, True, False])
    np.testing.assert_array_equal(np.asarray(info["success"]), [True, True, False])
    np.testing.assert_array_equal(np.asarray(obs[:2, :2]), [(SIZE - 2, SIZE - 2)] * 2)
    obs2, state, r2, d2, info = env.step(KEY, state, jnp.asarray([right, right, right]), params)
    np.testing.assert_array_equal(np.asarray(r2[:2]), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(obs2[:2]), np.asarray(obs[:2]))
    assert float(r2[2]) > 0 and not bool(info["episode_done"])


def test_observation_is_position_and_value():
    env = GridEnv(num_agents=256, size=SIZE)
    params = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(4), params)
    pos = np.asarray(state.agent)
    np.testing.assert_array_equal(np.asarray(obs[:, :2]), pos)
    d = np.abs(pos - (SIZE - 2)).sum(axis=1)
    np.testing.assert_allclose(np.asarray(obs[:, 2]), 1.0 / (d + 1.0), rtol=1e-6)


@pytest.mark.parametrize("start_max", [None, 5])
def test_starts_in_the_upper_left_part(start_max):
    env = GridEnv(num_agents=4096, size=SIZE, start_max=start_max)
    hi = (SIZE - 2) // 2 if start_max is None else start_max
    _, state = env.reset(jax.random.PRNGKey(1), env.default_params())
    pos = np.asarray(state.agent)
    assert pos.min() >= 1 and pos.max() <= hi
    cells = {tuple(p) for p in pos.tolist()}
    assert cells == {(x, y) for x in range(1, hi + 1) for y in range(1, hi + 1)}


@pytest.mark.parametrize("kw", [{"num_agents": 0}, {"size": 3}, {"start_max": 0},
                                {"start_max": SIZE - 1}])
def test_invalid_construction(kw):
    with pytest.raises(InputError):
        GridEnv(**kw)
