"""Plume environment rules on tiny hand-made fields where the right answer is known."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.envs import PlumeEnv
from mbmarl.fields import Field
from mbmarl.support.errors import InputError

KEY = jax.random.PRNGKey(0)
SPACING = 2.0
OFFSET = np.array([1000.0, 2000.0, -30.0])
NX, NY = 8, 6  # relative x in 0..14, y in 0..10, flat in z
SOURCE = (7, 5)  # grid indices of the maximum: relative (14, 10)


@pytest.fixture(scope="module")
def flat_field(make_grid_field) -> Field:
    """c = 1 + i along x (equal along y), except the source (i, j) = (7, 5) with c = 20."""

    def conc(i, j, k):
        return np.where((i == SOURCE[0]) & (j == SOURCE[1]), 20.0, 1.0 + i)

    return make_grid_field((NX, NY, 1), spacing=SPACING, offset=OFFSET, conc=conc)


@pytest.fixture(scope="module")
def flat_env(flat_field):
    return PlumeEnv(flat_field, num_agents=1)


def _index(fld, rel_xyz):
    rel = fld.points - fld.lower
    hits = np.flatnonzero(np.all(np.isclose(rel, rel_xyz), axis=1))
    assert len(hits) == 1, rel_xyz
    return int(hits[0])


def _action(params, direction):
    moves = np.asarray(params.moves)
    hits = np.flatnonzero(np.all(moves == np.asarray(direction, np.float32), axis=1))
    assert len(hits) == 1, direction
    return int(hits[0])


def _step_from(env, starts, directions, **replace):
    """One step of ``len(starts)`` agents placed on ``starts`` (relative xy or xyz)."""
    fld = env.field
    params = env.default_params()
    n = len(starts)
    assert env.num_agents == n
    starts = [tuple(s) + (0.0,) * (3 - len(s)) for s in starts]
    idx = jnp.asarray([_index(fld, s) for s in starts], jnp.int32)
    _, state = env.reset(KEY, params)
    state = state._replace(agent=idx, **replace)
    actions = jnp.asarray([_action(params, d) for d in directions], jnp.int32)
    obs, new, rewards, dones, info = jax.jit(env.step)(KEY, state, actions, params)
    return (np.asarray(obs, np.float64), np.asarray(rewards), np.asarray(dones),
            {k: np.asarray(v) for k, v in info.items()})


def _env(fld, n, **kw):
    return PlumeEnv(fld, num_agents=n, **kw)


PX, MX, PY, MY = (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)


def test_defaults_follow_the_field(flat_field, flat_env):
    assert flat_env.step_size == pytest.approx(SPACING)
    assert flat_env.detection_range == pytest.approx(2 * SPACING)
    np.testing.assert_allclose(flat_env.target, OFFSET + [14.0, 10.0, 0.0])
    moves = np.asarray(flat_env.default_params().moves)
    assert moves.shape == (4, 3)
    # actions come in (+axis, -axis) pairs: a ^ 1 undoes a (the gradient searcher relies on it)
    for a in range(4):
        np.testing.assert_array_equal(moves[a], -moves[a ^ 1])
        assert np.count_nonzero(moves[a]) == 1
    assert {tuple(m) for m in moves} == {PX, MX, PY, MY}


def test_concentration_rise_fall_equal(flat_field):
    env = _env(flat_field, 5)
    starts = [(2, 0), (4, 0), (4, 0), (6, 2), (0, 6)]
    dirs = [PX, MX, PY, MY, PY]
    obs, rewards, dones, info = _step_from(env, starts, dirs)
    # rise (c 2 -> 3), fall (3 -> 2), equal along y (3 -> 3), equal (4 -> 4), equal (1 -> 1)
    np.testing.assert_array_equal(rewards, [5.0, -5.0, -5.0, -5.0, -5.0])
    expect = np.array(starts, float) + np.array(dirs, float)[:, :2] * SPACING
    np.testing.assert_allclose(obs[:, :2], expect, atol=1e-5)  # relative to the lower corner
    np.testing.assert_allclose(obs[:, 2], 0.0)
    np.testing.assert_allclose(obs[:, 3], 1.0 + expect[:, 0] / SPACING, rtol=1e-6)
    assert not dones.any() and not info["success"].any()


def test_leaving_the_box_gives_minus_100_and_stays_inside(flat_field):
    env = _env(flat_field, 6)
    starts = [(0, 0), (0, 0), (14, 0), (6, 10), (0, 4), (0, 0)]
    dirs = [MX, MY, PX, PY, MX, PX]
    obs, rewards, dones, info = _step_from(env, starts, dirs)
    np.testing.assert_array_equal(rewards, [-100.0] * 5 + [5.0])
    # on a regular grid the clipped target is the agent's own point: it stays where it was
    np.testing.assert_allclose(obs[:5, :2], np.array(starts[:5], float), atol=1e-5)
    assert not dones.any() and not info["success"].any()


def test_leaving_the_box_with_a_long_step_ends_at_the_wall(flat_field):
    env = _env(flat_field, 3, step_size=3 * SPACING)
    obs, rewards, dones, _ = _step_from(env, [(2, 4), (12, 4), (4, 8)], [MX, PX, PY])
    np.testing.assert_array_equal(rewards, [-100.0, -100.0, -100.0])
    np.testing.assert_allclose(obs[:, :2], [(0, 4), (14, 4), (4, 10)], atol=1e-5)
    assert not dones.any()


def test_the_stay_wall_rule_keeps_the_agent_where_it_was(flat_field):
    """The paper's "go back into the boundary" read as "back to where it came from": the -100
    stays, the position does not change; a move inside the box is the same under both rules."""
    env = _env(flat_field, 4, step_size=3 * SPACING, wall="stay")
    starts = [(2, 4), (12, 4), (4, 8), (4, 4)]
    obs, rewards, dones, _ = _step_from(env, starts, [MX, PX, PY, PX])
    np.testing.assert_array_equal(rewards[:3], [-100.0, -100.0, -100.0])
    np.testing.assert_allclose(obs[:, :2], [(2, 4), (12, 4), (4, 8), (10, 4)], atol=1e-5)
    assert not dones.any()
    with pytest.raises(InputError, match="wall rule"):
        _env(flat_field, 1, wall="bounce")


def test_leaving_the_box_in_3d(small_field):
    env = _env(small_field, 3)
    top = float(small_field.extent[2])
    obs, rewards, _, _ = _step_from(env, [(0, 0, 0), (0, 0, top), (0, 0, 0)],
                                    [(0, 0, -1), (0, 0, 1), (0, 0, 1)])
    assert rewards[0] == -100.0 and rewards[1] == -100.0 and rewards[2] in (5.0, -5.0)
    np.testing.assert_allclose(obs[:, 2], [0.0, top, SPACING], atol=1e-5)


def test_found_within_detection_range(flat_field):
    env = _env(flat_field, 5)
    # target at relative (14, 10), detection range 4 (inclusive)
    starts = [(14, 2), (14, 4), (8, 10), (10, 8), (14, 8)]
    dirs = [PY, PY, PX, PX, PX]
    obs, rewards, dones, info = _step_from(env, starts, dirs)
    # 6 away: not found (equal c); exactly 4 away: found; found beats rise; 2.83 away: found;
    # already in range at the wall and moving out: found beats out of bounds
    np.testing.assert_array_equal(rewards, [-5.0, 100.0, 100.0, 100.0, 100.0])
    np.testing.assert_array_equal(dones, [False, True, True, True, True])
    np.testing.assert_array_equal(info["success"], dones)
    assert not info["failed"].any()


def test_detection_range_zero_needs_the_target_point(flat_field):
    env = _env(flat_field, 2, detection_range=0.0)
    _, rewards, dones, _ = _step_from(env, [(12, 10), (14, 6)], [PX, PY])
    np.testing.assert_array_equal(rewards, [100.0, -5.0])
    np.testing.assert_array_equal(dones, [True, False])


def test_found_agent_is_done_and_frozen(flat_field):
    env = _env(flat_field, 1)
    params = env.default_params()
    _, state = env.reset(KEY, params)
    state = state._replace(agent=jnp.asarray([_index(flat_field, (14, 4, 0))], jnp.int32))
    up = _action(params, PY)
    obs1, state, r1, d1, _ = env.step(KEY, state, jnp.asarray([up]), params)
    obs2, state, r2, d2, info = env.step(KEY, state, jnp.asarray([up]), params)
    assert float(r1[0]) == 100.0 and bool(d1[0])
    assert float(r2[0]) == 0.0 and bool(d2[0]) and bool(info["success"][0])
    np.testing.assert_array_equal(np.asarray(obs1), np.asarray(obs2))
    assert int(state.steps[0]) == 1


def _starts(env, n_keys=256):
    params = env.default_params()
    keys = jax.random.split(jax.random.PRNGKey(3), n_keys)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    return set(np.asarray(state.agent).reshape(-1).tolist())


def test_starts_cover_the_field_outside_detection_range(flat_field):
    env = _env(flat_field, 16)
    dist = np.linalg.norm(flat_field.points - flat_field.source, axis=1)
    valid = set(np.flatnonzero(dist > env.detection_range).tolist())
    assert 0 < len(valid) < flat_field.n
    assert _starts(env) == valid  # 4096 uniform draws over 42 points hit all of them


@pytest.mark.parametrize("rel_centre, radius", [((4.0, 4.0), 2.0), ((14.0, 10.0), 5.0)])
def test_starts_inside_start_region(flat_field, rel_centre, radius):
    centre = OFFSET + [*rel_centre, 0.0]  # start_center is in the field's own coordinates
    env = _env(flat_field, 8, start_center=centre, start_radius=radius)
    pts = flat_field.points
    ok = (np.linalg.norm(pts - centre, axis=1) <= radius) & (
        np.linalg.norm(pts - flat_field.source, axis=1) > env.detection_range)
    valid = set(np.flatnonzero(ok).tolist())
    assert 0 < len(valid) < 20
    assert _starts(env, 64) == valid


def test_start_region_within_detection_range_is_an_error(flat_field):
    with pytest.raises(InputError):
        PlumeEnv(flat_field, start_center=flat_field.source, start_radius=3.0)


def _random_transitions(env, steps, seed):
    """Random moves from random points; yields (old idx, actions, new idx, rewards, dones)."""
    params = env.default_params()
    step = jax.jit(env.step)
    _, state = env.reset(jax.random.PRNGKey(seed), params)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        idx = rng.integers(0, env.field.n, env.num_agents)
        acts = rng.integers(0, env.num_actions, env.num_agents)
        state = state._replace(agent=jnp.asarray(idx, jnp.int32),
                               done=jnp.zeros(env.num_agents, bool),
                               t=jnp.zeros((), jnp.int32))
        _, new, rewards, dones, _ = step(KEY, state, jnp.asarray(acts, jnp.int32), params)
        yield idx, acts, np.asarray(new.agent), np.asarray(rewards), np.asarray(dones)


def _wanted(env, idx, acts):
    fld = env.field
    moves = np.asarray(env.default_params().moves, np.float64)
    return (fld.points[idx] - fld.lower) + moves[acts] * env.step_size


def test_snap_is_exact_nearest_point_on_a_regular_grid(small_field):
    env = _env(small_field, 64)
    rel = small_field.points - small_field.lower
    for idx, acts, new, _, _ in _random_transitions(env, 10, seed=1):
        target = np.clip(_wanted(env, idx, acts), 0.0, small_field.extent)
        brute = np.linalg.norm(rel[None] - target[:, None], axis=2).argmin(axis=1)
        np.testing.assert_array_equal(new, brute)


def test_snap_on_irregular_cloud_matches_brute_force(utm_cloud_csv):
    from mbmarl.fields import load_field

    fld = load_field(utm_cloud_csv[0])
    env = _env(fld, 64, max_steps=10**6)
    rel = fld.points - fld.lower
    # the table holds the point nearest to each cell centre, so the snapped point is at most
    # 2 x (half cell diagonal) farther from the wanted position than the true nearest point
    slack = float(np.linalg.norm(env.lookup.cell)) + 1e-4
    exact = total = 0
    for idx, acts, new, _, _ in _random_transitions(env, 10, seed=2):
        target = np.clip(_wanted(env, idx, acts), 0.0, fld.extent)
        d_all = np.linalg.norm(rel[None] - target[:, None], axis=2)
        d_new = np.linalg.norm(rel[new] - target, axis=1)
        assert np.all(d_new <= d_all.min(axis=1) + slack)
        assert np.all((rel[new] >= 0) & (rel[new] <= fld.extent))  # always a point in the box
        exact += int((new == d_all.argmin(axis=1)).sum())
        total += len(new)
    assert exact / total > 0.5, "the lookup should mostly return the true nearest point"


def test_rewards_follow_the_rules_on_irregular_cloud(utm_cloud_csv):
    from mbmarl.fields import load_field

    fld = load_field(utm_cloud_csv[0])
    env = _env(fld, 64, max_steps=10**6, step_size=1.5 * fld.spacing)
    rel = fld.points - fld.lower
    target = env.target - fld.lower
    conc32 = fld.conc.astype(np.float32)
    seen = set()
    for idx, acts, new, rewards, dones in _random_transitions(env, 20, seed=3):
        want = _wanted(env, idx, acts)
        tol = 1e-4 * env.step_size
        out = np.any((want < -tol) | (want > fld.extent + tol), axis=1)
        found = np.linalg.norm(rel[new] - target, axis=1) <= env.detection_range
        rose = conc32[new] > conc32[idx]
        expect = np.where(found, 100.0, np.where(out, -100.0, np.where(rose, 5.0, -5.0)))
        np.testing.assert_array_equal(rewards, expect)
        np.testing.assert_array_equal(dones, found)
        seen |= set(expect.tolist())
    assert seen >= {5.0, -5.0, -100.0}  # the random moves exercised the rules


def test_lookup_cells_hold_the_point_nearest_their_centre(utm_cloud_csv):
    from mbmarl.fields import build_lookup, load_field

    fld = load_field(utm_cloud_csv[0])
    lu = build_lookup(fld)
    shape = np.asarray(lu.shape)
    assert shape.prod() == len(lu.table)
    ijk = np.stack(np.unravel_index(np.arange(len(lu.table)), shape), axis=1)
    centres = (ijk + 0.5) * lu.cell
    # the cells cover the box, and no row of cells lies wholly outside it
    assert np.all(shape * lu.cell >= fld.extent) and np.all((shape - 1) * lu.cell <= fld.extent)
    rel = fld.points - fld.lower
    sample = np.random.default_rng(0).choice(len(centres), 2000, replace=False)
    d = np.linalg.norm(rel[None] - centres[sample, None], axis=2)
    np.testing.assert_array_equal(lu.table[sample], d.argmin(axis=1))
