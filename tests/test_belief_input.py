"""The belief-input policy (algos/belief_input.py): its encoder's belief and image, the link,
one fusion per place, training and acting through the registry at 1 and several agents."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos import registry
from mbmarl.algos.belief_input import EXTRA, BeliefInputConfig, belief_encoder
from mbmarl.core import loop
from mbmarl.core.inputs import RunInputs
from mbmarl.core.rollout import rollout
from mbmarl.envs.plume import PlumeEnv
from mbmarl.envs.plume_family import PlumeBankEnv
from mbmarl.fields.family import load_family
from mbmarl.support.errors import InputError

CFG = BeliefInputConfig(hypotheses=8, belief_spacing=4.0, view_spacing=4.0, hidden=16)


@pytest.fixture(scope="module")
def env(small_field):
    return PlumeEnv(small_field, num_agents=3, max_steps=30)


def _compiled(e):
    # one program per shape: called op by op, each of these tests was seconds of small compiles
    return e._replace(init=jax.jit(e.init), step=jax.jit(e.step))


@pytest.fixture(scope="module")
def enc(env):
    return _compiled(belief_encoder(env, CFG))


def _obs(env, points):
    p = env.default_params()
    return jnp.concatenate([p.points[jnp.asarray(points)],
                            p.conc[jnp.asarray(points)][:, None]], -1)


def _image(enc, feats):
    side = int(round(np.sqrt(enc.dim - EXTRA)))
    return np.asarray(feats[..., : side * side]).reshape(*feats.shape[:-1], side, side) ** 2


def test_the_belief_is_a_distribution_and_the_image_holds_all_of_it_anywhere(env, enc):
    """Corners and centre alike: the egocentric image spans twice the box, so the whole
    source belief is in view wherever the agent stands."""
    pts = np.asarray(env.default_params().points)
    corners = [int(np.argmin(pts.sum(1))), int(np.argmax(pts.sum(1))), len(pts) // 2]
    s = enc.init(None, _obs(env, corners))
    s, feats = enc.step(jax.random.PRNGKey(0), s, _obs(env, corners), 0.5)
    logb, _ = s
    np.testing.assert_allclose(np.exp(np.asarray(logb)).sum((1, 2)), 1.0, rtol=1e-4)
    np.testing.assert_allclose(_image(enc, feats).sum((1, 2)), 1.0, rtol=1e-4)
    assert np.all(np.isfinite(np.asarray(feats)))


def test_a_belief_on_one_cell_appears_where_that_cell_lies_from_the_agent(env, enc):
    s = enc.init(None, _obs(env, [0, 0, 0]))
    logb, visited = s
    src = (12.0, 8.0, 4.0)  # a cell of the 4 m belief grid
    cells = np.stack(np.meshgrid(*[np.linspace(0, e, int(round(e / 4)) + 1)
                                   for e in (20.0, 20.0, 8.0)], indexing="ij"), 0).reshape(3, -1)
    c = int(np.argmin(((cells.T - np.asarray(src)) ** 2).sum(1)))
    spike = jnp.full(logb.shape, -1e30).at[:, :, c].set(0.0)
    at = _obs(env, [0, 0, 0])  # the corner (0, 0, 0), far from the source
    _, feats = enc.step(jax.random.PRNGKey(0), (spike, visited), at, 1.0)
    image = _image(enc, feats[0])
    half = image.shape[0] // 2
    i, j = np.unravel_index(np.argmax(image), image.shape)
    assert (i - half, j - half) == (3, 2)  # 12 m and 8 m at 4 m a bin
    assert image.max() == pytest.approx(1.0, abs=1e-5)
    assert float(feats[0, -EXTRA]) == pytest.approx(4.0 / 8.0, abs=1e-5)  # the source above, box 8


def test_a_place_is_fused_once_and_the_link_decides_what_arrives(env, enc):
    pts = [5, 200, 400]
    obs = _obs(env, pts)
    s0 = enc.init(None, obs)
    # alone (p 1), a second step at the same places brings nothing: the belief stays
    s1, _ = enc.step(jax.random.PRNGKey(1), s0, obs, 1.0)
    s2, _ = enc.step(jax.random.PRNGKey(2), s1, obs, 1.0)
    np.testing.assert_array_equal(np.asarray(s2[0]), np.asarray(s1[0]))
    assert not np.allclose(np.asarray(s1[0]), np.asarray(s0[0]))
    # p 1: only the own reading; p 0: everyone's, so the beliefs of 0 and 1 differ by less
    alone, _ = enc.step(jax.random.PRNGKey(1), s0, obs, 1.0)
    shared, _ = enc.step(jax.random.PRNGKey(1), s0, obs, 0.0)
    assert np.asarray(alone[1]).sum() == 3 and np.asarray(shared[1]).sum() == 9
    src = lambda s, r: np.exp(np.asarray(jax.scipy.special.logsumexp(s[0][r], axis=0)))  # noqa: E731
    gap = lambda s: np.abs(src(s, 0) - src(s, 1)).sum()  # noqa: E731
    assert gap(shared) < gap(alone)


def test_it_trains_and_acts_through_the_registry_at_one_and_three_agents(small_field):
    algo = registry.get(registry.BELIEF_INPUT)
    assert algo.learns_online and "comm" in algo.needs and "one-field" not in algo.needs
    assert registry.get(registry.RECURRENT).learns_online
    for n in (1, 3):
        env = PlumeEnv(small_field, num_agents=n, max_steps=12)
        init, run_chunk = algo.make_trainer(env, env.default_params(), CFG)
        inputs = RunInputs(comm_loss=jnp.asarray(0.5))
        carry = init(jax.random.PRNGKey(0), inputs)
        carry, metrics = run_chunk(carry, jax.random.split(jax.random.PRNGKey(1), 2), inputs)
        assert int(carry.episodes) == 2 and np.all(np.isfinite(metrics["entropy"]))
        # built where the evaluation builds it: inside the traced episode, params traced
        success = jax.jit(lambda prm, inp, env=env: rollout(
            env, env.default_params(), algo.controller(prm, inp, CFG, env),
            jax.random.PRNGKey(3), 12).success)(algo.params(carry), inputs)
        assert success.shape == (n,)


@pytest.mark.slow  # three trainings compared: about 20 s
def test_a_seed_gives_the_same_training(env):
    algo = registry.get(registry.BELIEF_INPUT)
    keys = jnp.stack([loop.phase_key(s, "online", algo.name) for s in (5,)])
    runs = []
    for _ in range(2):
        init, run_chunk = algo.make_trainer(env, env.default_params(), CFG)
        carry, _ = loop.drive(init, run_chunk, keys, 2, 2, RunInputs(comm_loss=jnp.full(1, 0.5)))
        runs.append(jax.tree_util.tree_leaves(carry.params))
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_one_encoder_serves_every_field_of_a_bank(small_family):
    _, fields = load_family(small_family, "train")
    bank = PlumeBankEnv(fields, num_agents=2, max_steps=10)
    init, run_chunk = registry.get(registry.BELIEF_INPUT).make_trainer(
        bank, bank.default_params(), CFG)
    inputs = RunInputs(comm_loss=jnp.asarray(0.5))
    carry, metrics = run_chunk(init(jax.random.PRNGKey(0), inputs),
                               jax.random.split(jax.random.PRNGKey(2), 3), inputs)
    assert np.all(np.isfinite(metrics["value_loss"]))


def test_the_image_does_not_depend_on_the_box(env, steady_field):
    """The same features on a 20 m box and a 100 m one; what lies beyond the image is counted
    in its edge bins, so the image still holds the whole belief."""
    import dataclasses

    cfg = dataclasses.replace(CFG, view_bins=3)
    small = _compiled(belief_encoder(env, cfg))
    big = belief_encoder(PlumeEnv(steady_field, 2), cfg)
    assert small.dim == big.dim == 9 + EXTRA
    obs = _obs(env, [0, 1])
    _, feats = small.step(jax.random.PRNGKey(0), small.init(None, obs), obs, 1.0)
    image = _image(small, feats)
    np.testing.assert_allclose(image.sum((1, 2)), 1.0, rtol=1e-4)
    assert image[0, 2, 2] > 0.5  # from the corner, most of the box lies up and right, far


@pytest.mark.parametrize("bad", [{"belief_spacing": 0.0}, {"view_spacing": float("nan")},
                                 {"view_bins": 4},
                                 {"hypotheses": 0}, {"outlier": 1.0}])
def test_impossible_settings_are_refused(bad, env):
    import dataclasses

    with pytest.raises(InputError):
        belief_encoder(env, dataclasses.replace(CFG, **bad))


def test_a_belief_spacing_far_below_the_field_is_refused_before_any_array():
    # the axes of 2e20 cells used to be built (and their int64 product could wrap) first
    from mbmarl.algos.belief_input import BeliefInputConfig, encoder_constants, memory_bytes
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import default_field
    from mbmarl.support.errors import InputError

    env = PlumeEnv(default_field(), 2)
    cfg = BeliefInputConfig(belief_spacing=1e-5)
    with pytest.raises(InputError, match="cells at spacing 1e-05 is too large"):
        encoder_constants(env, cfg)
    assert memory_bytes(env, cfg, 1) > 1e20  # the estimate counts them without building them
