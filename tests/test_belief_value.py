"""The belief-value searcher (mbmarl.algos.belief_value) on tiny worlds: the lookahead's obvious
move, the Bellman target's known answers, same seed same run, and a briefly trained tiny model
against a random walk."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos import belief_value as BV
from mbmarl.algos import belief_value_train as BVT
from mbmarl.algos import registry
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.algos.belief_value_config import BeliefValueConfig
from mbmarl.core.rollout import run_trials, summarize
from mbmarl.envs.source_tracking import SourceTrackingEnv
from mbmarl.support.errors import InputError
from mbmarl.support.names import RANDOM

V0 = 1.0 + math.log(2.0)  # the value every belief gets from a network whose parameters are 0


def _zero_net(env, hidden=(4,)):
    params = BV.init_value(jax.random.PRNGKey(0), env, hidden)
    return jax.tree_util.tree_map(jnp.zeros_like, params) | {"scale": params["scale"]}


@pytest.fixture(scope="module")
def grid2d():  # 2-D, 7 x 7
    return SourceTrackingEnv(1, ndim=2, lambda_over_dx=2.0, R_dt=2.0, Ngrid=7, max_steps=40)


@pytest.fixture(scope="module")
def line():  # 1-D, 11 cells
    return SourceTrackingEnv(1, ndim=1, lambda_over_dx=2.0, R_dt=2.0, Ngrid=11, max_steps=60)


def _looks(env):
    """The lookahead of ``env``'s model, compiled once (eagerly it dispatches op by op)."""
    m = T.build_model(env)
    return m, jax.jit(lambda p, b, x: BV.lookahead(m, p, b, x))


def _point(env, cell):
    b = np.zeros((env.Ngrid,) * env.ndim, np.float32)
    b[tuple(cell)] = 1.0
    return jnp.asarray(b)


def test_the_network_reads_the_belief_with_the_agent_at_the_centre(grid2d):
    m = T.build_model(grid2d)
    n = grid2d.Ngrid
    for at, src in (((3, 3), (4, 3)), ((0, 6), (1, 6)), ((6, 0), (6, 1))):
        ego = np.asarray(BV.egocentric(m, _point(grid2d, src), jnp.asarray(at)))
        assert ego.shape == (2 * n - 1,) * 2 and ego.sum() == 1.0
        want = tuple(n - 1 + s - a for s, a in zip(src, at, strict=True))
        assert ego[want] == 1.0  # the source's offset from the agent, wherever the agent is
    x = jnp.arange(13.0 * 13).reshape(13, 13)
    seen = {np.asarray(BV.transform(x, k, 2)).tobytes() for k in range(BV.symmetries(2))}
    assert len(seen) == 8 and float(BV.transform(x, 0, 2)[6, 6]) == float(x[6, 6])


LOOKS2D: dict = {}


@pytest.mark.parametrize("offset, move", [((1, 0), 1), ((-1, 0), 0), ((0, 1), 3), ((0, -1), 2)])
def test_the_lookahead_steps_onto_the_cell_that_holds_all_the_mass(grid2d, offset, move):
    _, look = LOOKS2D.setdefault("2d", _looks(grid2d))
    x = jnp.asarray([3, 3])
    b = _point(grid2d, (3 + offset[0], 3 + offset[1]))
    q = np.asarray(look(_zero_net(grid2d), b, x))
    assert int(np.argmin(q)) == move  # OTTO's numbers: 2 axis + (sign > 0)
    assert q[move] == pytest.approx(1.0)  # found on landing: one step
    others = np.delete(q, move)
    np.testing.assert_allclose(others, 1.0 + V0, rtol=1e-6)  # a miss, then V of what is left


def test_the_bellman_target_of_known_beliefs(line):
    m, look = _looks(line)
    target = jax.jit(lambda p, b, x: BV.bellman_target(m, p, b, x))
    x = jnp.asarray([5])
    zero = _zero_net(line, (8,))
    other = BV.init_value(jax.random.PRNGKey(3), line, (8,))  # any network at all
    assert float(target(other, _point(line, (7,)), x)) != pytest.approx(1.0 + V0, rel=1e-3)
    adjacent = _point(line, (6,))
    for net in (zero, other):  # the source is surely next door: 1 step, whatever V says
        assert float(target(net, adjacent, x)) == pytest.approx(1.0, abs=1e-6)
    two_away = _point(line, (7,))
    assert float(target(zero, two_away, x)) == pytest.approx(1.0 + V0, rel=1e-6)
    split = jnp.zeros(line.Ngrid).at[6].set(0.5).at[1].set(0.5)  # half next door, half far
    assert float(target(zero, split, x)) == pytest.approx(1.0 + 0.5 * V0, rel=1e-6)
    # on the grid's edge the move off it is never taken
    q = np.asarray(look(zero, _point(line, (1,)), jnp.asarray([0])))
    assert np.isinf(q[0]) and q[1] == pytest.approx(1.0)


TINY = BeliefValueConfig(hidden=(16, 16), lanes=16, batch_size=32, gd_steps=4,
                         buffer_size=3000, learning_starts=200, iterations=300, eval_every=300,
                         eval_episodes=8, eps_decay=60.0, episode_limit=60)


@pytest.fixture(scope="module")
def trained(line):
    final, best, history = BVT.train(line, TINY, seed=0, log=lambda s: None)
    return final, best, history


def test_same_seed_same_parameters_and_same_episodes(line, trained):
    final, _, history = trained
    again, _, history2 = BVT.train(line, TINY, seed=0, log=lambda s: None)
    for a, b in zip(jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(again),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(history["loss"], history2["loss"])  # NaN before learning
    assert history["eval"] == history2["eval"] or [e["mean"] for e in history["eval"]] == \
        [e["mean"] for e in history2["eval"]]
    other, _, _ = BVT.train(line, TINY, seed=1, log=lambda s: None)
    assert not np.array_equal(np.asarray(final["layers"][0]["w"]),
                              np.asarray(other["layers"][0]["w"]))  # the seed matters
    key = jax.random.PRNGKey(7)
    r1, r2 = (jax.device_get(BV.value_episodes(line, final, key, 8)) for _ in range(2))
    np.testing.assert_array_equal(r1.arrival, r2.arrival)
    np.testing.assert_array_equal(r1.steps, r2.steps)


def test_a_briefly_trained_tiny_model_beats_a_random_walk(line, trained):
    _, best, history = trained
    assert np.isfinite(history["loss"][-1]) and history["eval"][-1]["failed"] == 0
    p = line.default_params()
    key = jax.random.PRNGKey(11)
    ours = summarize(jax.device_get(run_trials(
        line, p, BV.value_controller(best, line), key, 200, line.max_steps, False, True)),
        line.max_steps)
    walk = summarize(jax.device_get(run_trials(
        line, p, registry.get(RANDOM).controller(None, None, None, line), key, 200,
        line.max_steps, False, True)), line.max_steps)
    assert ours["success_rate"] > 0.95
    mine, theirs = ours["agent_steps_failures_at_limit"], walk["agent_steps_failures_at_limit"]
    assert mine < 0.6 * theirs, (mine, theirs)


def test_protocol_lanes_learn_and_a_warm_start_begins_from_the_saved_network(line, tmp_path):
    """Half the lanes under OTTO's protocol (no source drawn): the network still learns (no
    failure left, the charged mean below the untrained one's); a run from that saved network
    with no gradient step ends with exactly it."""
    import dataclasses

    cfg = dataclasses.replace(TINY, protocol_lanes=8)
    final, _, history = BVT.train(line, cfg, seed=0, log=lambda s: None)
    first, last = history["eval"][0], history["eval"][-1]
    assert np.isfinite(history["loss"][-1]) and last["failed"] == 0 < first["failed"]
    assert last["mean_failures_at_limit"] < first["mean_failures_at_limit"]
    path = BV.save_model(tmp_path / "m.npz", final, line)
    warm = dataclasses.replace(cfg, init_model=str(path), gd_steps=0, iterations=2,
                               eval_every=2)
    again, _, _ = BVT.train(line, warm, seed=5, log=lambda s: None)
    for a, b in zip(jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(again),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(InputError, match="hidden layers"):
        BVT.train(line, dataclasses.replace(warm, hidden=(8,)), log=lambda s: None)


def test_a_model_for_another_world_is_refused_in_one_line(line, tmp_path):
    params = BV.init_value(jax.random.PRNGKey(0), line, (4,))
    path = BV.save_model(tmp_path / "m.npz", params, line)
    back = BV.load_model(path, line)
    np.testing.assert_array_equal(np.asarray(back["layers"][0]["w"]),
                                  np.asarray(params["layers"][0]["w"]))
    other = SourceTrackingEnv(1, ndim=1, lambda_over_dx=2.0, R_dt=2.0, Ngrid=13)
    with pytest.raises(InputError, match="belief window") as exc:
        BV.load_model(path, other)
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="another world"):
        BV.load_model(path, SourceTrackingEnv(1, ndim=1, lambda_over_dx=2.0, R_dt=1.0, Ngrid=11))
    with pytest.raises(InputError, match="model=PATH"):
        registry.get(registry.BELIEF_VALUE).controller(None, None, BeliefValueConfig(), line)
