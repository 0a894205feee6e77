"""R&ESN (replicas with structured noise) and the behavior filter (reward filter, KL, diversity)."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos import behavior_filter as bf
from mbmarl.algos import resn
from mbmarl.algos.bcq import BCQConfig, admitted, init_bcq
from mbmarl.algos.behavior_filter import (
    kl_matrix,
    reward_filter,
    sample_test_states,
    select_diverse,
)
from mbmarl.core.nets import init_mlp, mlp_sizes
from mbmarl.envs.grid import GridEnv
from mbmarl.envs.plume import PlumeEnv
from mbmarl.fields import steady_plume

K = 5
# compiled once per shape (the eager vmap would dispatch every op on its own)
replicate_with_noise = jax.jit(resn.replicate_with_noise, static_argnums=(2,))
action_distributions = jax.jit(bf.action_distributions, static_argnames=("tau",))


@pytest.fixture(scope="module")
def q():
    # two hidden layers, so that "per layer" is tested on layers of different magnitude
    p = init_mlp(jax.random.PRNGKey(0), mlp_sizes(4, (32, 16), 6), jnp.array([2.0, 2, 2, 1]))
    p["layers"][1]["w"] = p["layers"][1]["w"] * 10.0
    return p


@pytest.fixture(scope="module")
def replicas(q):
    return replicate_with_noise(jax.random.PRNGKey(1), q, K)


def _copy(stacked, i):
    return jax.tree_util.tree_map(lambda x: x[i], stacked)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b), strict=True))


# ---- R&ESN -----------------------------------------------------------------------------------


def test_replicas_are_stacked(q, replicas):
    for x, y in zip(_leaves(replicas), _leaves(q), strict=True):
        assert x.shape == (K, *y.shape)


@pytest.mark.parametrize("scale", [1.0, 0.25])
def test_noise_bounded_by_the_layers_mean_abs_weight(q, scale):
    reps = replicate_with_noise(jax.random.PRNGKey(2), q, K, scale)
    for layer, noisy in zip(q["layers"], reps["layers"], strict=True):
        w = np.asarray(layer["w"])
        m = scale * np.abs(w).mean()
        delta = np.abs(np.asarray(noisy["w"]) - w[None])
        assert (delta <= m * (1 + 1e-5) + 1e-7).all()
        # uniform on [-m, m]: the spread uses most of the bound (not, e.g., a global mean)
        assert delta.max() > 0.9 * m
        assert delta.mean() == pytest.approx(m / 2, rel=0.15)
    assert reps["layers"][1]["w"].shape[0] == K


def test_biases_and_scale_unchanged(q, replicas):
    for i in range(K):
        c = _copy(replicas, i)
        np.testing.assert_array_equal(c["scale"], q["scale"])
        for layer, noisy in zip(q["layers"], c["layers"], strict=True):
            np.testing.assert_array_equal(noisy["b"], layer["b"])


def test_copies_differ_from_each_other_and_the_original(q, replicas):
    copies = [_copy(replicas, i) for i in range(K)]
    for c in copies:
        for layer, noisy in zip(q["layers"], c["layers"], strict=True):
            assert not np.array_equal(noisy["w"], layer["w"])  # every layer is perturbed
    for a, b in itertools.combinations(copies, 2):
        assert not _equal(a, b)


def test_zero_noise_gives_exact_copies(q):
    reps = replicate_with_noise(jax.random.PRNGKey(3), q, K, 0.0)
    for i in range(K):
        assert _equal(_copy(reps, i), q)


def test_replication_is_deterministic_for_a_key(q, replicas):
    again = replicate_with_noise(jax.random.PRNGKey(1), q, K)
    assert _equal(again, replicas)
    other = replicate_with_noise(jax.random.PRNGKey(9), q, K)
    assert not _equal(other, replicas)


# ---- KL matrix and diversity -----------------------------------------------------------------


def _random_dists(key, p=4, s=10, a=5):
    return jax.nn.softmax(jax.random.normal(key, (p, s, a)) * 2, axis=-1)


def _kl_brute(d):
    d = np.asarray(d, np.float64)
    p = d.shape[0]
    out = np.zeros((p, p))
    for i, j in itertools.product(range(p), repeat=2):
        out[i, j] = (d[j] * (np.log(d[j]) - np.log(d[i]))).sum(-1).mean()
    return out


def test_kl_matrix_properties_and_brute_force():
    d = _random_dists(jax.random.PRNGKey(0))
    kl = kl_matrix(d)
    assert kl.shape == (4, 4)
    np.testing.assert_array_equal(np.diag(kl), 0.0)
    assert (kl >= 0).all()
    np.testing.assert_allclose(kl, _kl_brute(d), rtol=1e-4, atol=1e-6)
    off = kl[~np.eye(4, dtype=bool)]
    assert (off > 0).all()  # different distributions are at a positive distance
    assert not np.allclose(kl, kl.T)  # KL is not symmetric


def test_kl_matrix_zero_for_identical_models():
    one = _random_dists(jax.random.PRNGKey(1), p=1)
    kl = kl_matrix(jnp.repeat(one, 3, axis=0))
    np.testing.assert_allclose(kl, 0.0, atol=1e-6)


def test_kl_matrix_hand_computed_one_state_two_actions():
    o0, o1 = np.array([0.5, 0.5]), np.array([0.9, 0.1])
    d = jnp.asarray(np.stack([o0, o1])[:, None, :], jnp.float32)  # [P=2, S=1, A=2]
    kl = kl_matrix(d)
    kl01 = 0.9 * np.log(0.9 / 0.5) + 0.1 * np.log(0.1 / 0.5)  # sum_a O_1 (log O_1 - log O_0)
    kl10 = 0.5 * np.log(0.5 / 0.9) + 0.5 * np.log(0.5 / 0.1)
    assert kl[0, 1] == pytest.approx(kl01, rel=1e-5)
    assert kl[1, 0] == pytest.approx(kl10, rel=1e-5)
    # a second state where both agree halves the mean
    d2 = jnp.asarray(np.stack([[o0, o0], [o1, o0]]), jnp.float32)
    assert kl_matrix(d2)[0, 1] == pytest.approx(kl01 / 2, rel=1e-5)


def test_select_diverse_picks_the_largest_row_sums():
    rng = np.random.default_rng(0)
    for n in (1, 2, 4):
        kl = rng.uniform(0, 1, (6, 6))
        np.fill_diagonal(kl, 0.0)
        chosen, klv = select_diverse(kl, n)
        np.testing.assert_allclose(klv, kl.sum(1))
        assert len(chosen) == n and list(chosen) == sorted(chosen)
        assert set(chosen.tolist()) == set(np.argsort(-kl.sum(1))[:n].tolist())
        others = np.setdiff1d(np.arange(6), chosen)
        assert klv[chosen].min() >= klv[others].max()


def test_select_diverse_ignores_the_diagonal():
    kl = np.array([[100.0, 1.0, 1.0], [2.0, 0.0, 2.0], [0.5, 0.5, 0.0]])
    chosen, klv = select_diverse(kl, 1)
    np.testing.assert_allclose(klv, [2.0, 4.0, 1.0])
    assert chosen.tolist() == [1]


def test_reward_filter_drops_below_median():
    rewards = np.array([5.0, 1.0, 3.0, 2.0, 4.0])
    assert reward_filter(rewards, 2).tolist() == [0, 2, 4]  # median 3
    assert reward_filter(rewards, 1).tolist() == [0, 2, 4]


def test_reward_filter_keeps_at_least_n_best():
    rewards = np.array([5.0, 1.0, 3.0, 2.0, 4.0])
    assert reward_filter(rewards, 4).tolist() == [0, 2, 3, 4]
    assert reward_filter(rewards, 5).tolist() == [0, 1, 2, 3, 4]
    rng = np.random.default_rng(1)
    for _ in range(20):
        r = rng.normal(size=8)
        n = int(rng.integers(1, 9))
        kept = reward_filter(r, n)
        assert len(kept) >= n
        assert set(np.argsort(-r)[:n].tolist()) <= set(kept.tolist())
        med = np.median(r)
        assert set(np.flatnonzero(r >= med).tolist()) <= set(kept.tolist())
        dropped = np.setdiff1d(np.arange(8), kept)
        assert (r[dropped] < med).all()


# ---- action distributions and test states ----------------------------------------------------


@pytest.fixture(scope="module")
def bcq_params():
    cfg = BCQConfig(hidden=(16,))
    p = init_bcq(jax.random.PRNGKey(4), 3, 4, cfg)
    last = p["g"]["layers"][-1]
    p["g"]["layers"][-1] = {"w": last["w"] * 8, "b": last["b"] * 8}  # a picky G
    return p


@pytest.mark.parametrize("tau", [0.0, 0.3, 1.0])
def test_action_distributions_are_distributions(bcq_params, tau):
    stack = replicate_with_noise(jax.random.PRNGKey(5), bcq_params["q"], K)
    states = jax.random.normal(jax.random.PRNGKey(6), (50, 3)) * 3
    smoothing = 1e-3
    d = np.asarray(action_distributions(stack, bcq_params["g"], states, tau, smoothing=smoothing))
    assert d.shape == (K, 50, 4)
    np.testing.assert_allclose(d.sum(-1), 1.0, atol=1e-5)
    assert (d > 0).all()  # smoothed: every KL is finite
    ok = np.asarray(admitted(bcq_params["g"], states, tau))
    # actions the filter excludes get only the smoothing mass
    np.testing.assert_allclose(d[:, ~ok], smoothing / 4, rtol=1e-4)
    if tau == 0.0:
        assert ok.all()
    else:
        assert not ok.all()


def test_action_distributions_temperature_sharpens(bcq_params):
    stack = replicate_with_noise(jax.random.PRNGKey(5), bcq_params["q"], K)
    states = jax.random.normal(jax.random.PRNGKey(7), (50, 3)) * 3
    hot = np.asarray(action_distributions(stack, bcq_params["g"], states, 0.0, temperature=10.0))
    cold = np.asarray(action_distributions(stack, bcq_params["g"], states, 0.0, temperature=0.1))
    assert cold.max(-1).mean() > hot.max(-1).mean()


@pytest.mark.parametrize("count", [100, 7])
def test_sample_test_states_grid(count):
    env = GridEnv(num_agents=2, size=8, max_steps=30)
    s = np.asarray(sample_test_states(env, env.default_params(), jax.random.PRNGKey(0), count))
    assert s.shape == (count, env.obs_dim)
    # reset observations: start cells of the upper-left part, with their value reading
    assert ((s[:, :2] >= 1) & (s[:, :2] <= env.start_max)).all()
    d = np.abs(s[:, :2] - (env.size - 2)).sum(-1)
    np.testing.assert_allclose(s[:, 2], 1.0 / (d + 1.0), rtol=1e-6)
    if count == 100:
        assert len({tuple(r) for r in s[:, :2].tolist()}) > 1


def test_sample_test_states_plume_is_deterministic():
    env = PlumeEnv(steady_plume(extent=(16, 16, 4), spacing=2, source=(8, 8, 2)), 2, max_steps=40)
    params = env.default_params()
    a = np.asarray(sample_test_states(env, params, jax.random.PRNGKey(1), 100))
    b = np.asarray(sample_test_states(env, params, jax.random.PRNGKey(1), 100))
    assert a.shape == (100, env.obs_dim)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, sample_test_states(env, params, jax.random.PRNGKey(2), 100))


def _kl_of(kl):
    return lambda kept: kl[np.ix_(kept, kept)]


def test_choose_paper_is_reward_filter_then_largest_klv():
    rng = np.random.default_rng(3)
    scores, kl = rng.normal(size=8), rng.uniform(size=(8, 8))
    chosen, kept, klv = bf.choose(scores, _kl_of(kl), 3, "paper")
    np.testing.assert_array_equal(kept, reward_filter(scores, 3))
    local, want_klv = select_diverse(kl[np.ix_(kept, kept)], 3)
    np.testing.assert_array_equal(chosen, kept[local])
    np.testing.assert_allclose(klv, want_klv)


def test_choose_top_takes_the_best_scores_whatever_the_kl():
    scores = np.array([0.1, 0.9, 0.5, 0.8, 0.2])
    kl = np.ones((5, 5))
    kl[0] = kl[:, 0] = 100.0  # the worst model is by far the most different
    chosen, _, _ = bf.choose(scores, _kl_of(kl), 2, "top")
    assert chosen.tolist() == [1, 3]


def test_choose_diverse_good_never_takes_a_model_outside_the_margin():
    scores = np.array([1.0, 0.95, 0.5, 0.4, 0.1, 0.0])
    kl = np.ones((6, 6))
    kl[2:, :] = kl[:, 2:] = 50.0  # the bad models are the diverse ones
    chosen, kept, _ = bf.choose(scores, _kl_of(kl), 2, "diverse-good", margin=0.1)
    assert kept.tolist() == [0, 1] and chosen.tolist() == [0, 1]
    paper, kept, _ = bf.choose(scores, _kl_of(kl), 2, "paper")
    assert kept.tolist() == [0, 1, 2] and 2 in paper  # above the median, the most different
    # fewer good models than behaviors: the n best stay
    chosen, kept, _ = bf.choose(scores, _kl_of(kl), 4, "diverse-good", margin=0.01)
    assert kept.tolist() == [0, 1, 2, 3] and len(chosen) == 4


def test_success_score_ranks_by_success_then_speed():
    # [P=3, episodes=2, n=2]; model 1 succeeds most, model 2 as often as 0 but faster
    success = np.array([[[1, 0], [0, 0]], [[1, 1], [1, 0]], [[1, 0], [0, 0]]], bool)
    steps = np.array([[[90, 100], [100, 100]], [[50, 50], [50, 100]],
                      [[10, 100], [100, 100]]])
    returns = np.zeros(success.shape)
    s = bf.pool_scores(returns, success, steps, 100, "success")
    assert np.argsort(-s).tolist() == [1, 2, 0]
    np.testing.assert_allclose(s, [0.25, 0.75, 0.25], atol=1e-5)
    r = bf.pool_scores(returns + np.arange(3)[:, None, None], success, steps, 100, "reward")
    np.testing.assert_allclose(r, [0, 1, 2])


def test_calibrated_noise_hits_the_target_agreement_and_falls_with_the_scale():
    p = init_bcq(jax.random.PRNGKey(0), 4, 6, BCQConfig(hidden=(32, 32)), np.ones(4))
    states = jax.random.normal(jax.random.PRNGKey(1), (400, 4))
    key = jax.random.PRNGKey(2)

    def agreement(scale):
        copies = replicate_with_noise(key, p["q"], 3, scale)
        return float(resn.action_agreement(copies, p["q"], p["g"], states, 0.3))

    assert agreement(0.0) == 1.0
    assert agreement(0.05) > agreement(0.5) > agreement(5.0)
    scales = []
    for target in (0.4, 0.8):
        s = resn.calibrated_scale(key, p["q"], 3, p["g"], states, 0.3, target)
        assert abs(agreement(s) - target) < 0.02
        scales.append(s)
    assert scales[0] > scales[1]  # less agreement needs more noise
