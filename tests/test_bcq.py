"""Discrete BCQ: the paper's limits (tau = 0 is Q-learning, tau = 1 is cloning) and its filter."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mbmarl.algos.bcq import (
    NEG,
    BCQConfig,
    _q_of,
    admitted,
    bcq_act,
    bcq_next_value,
    dataset_transitions,
    imitation_loss,
    init_bcq,
    make_bcq_trainer,
)
from mbmarl.artifacts.data import Dataset
from mbmarl.core.nets import apply_mlp
from mbmarl.core.qlearn import Transition, init_qstate, max_next, q_update
from mbmarl.envs.grid import MOVES
from mbmarl.support.errors import InputError

OBS_DIM, A = 3, 4
SMALL = BCQConfig(hidden=(16,), batch_size=16)


def _params(seed, g_gain=1.0, cfg=SMALL):
    """Random BCQ params; ``g_gain`` sharpens G so that intermediate tau filters out actions."""
    p = init_bcq(jax.random.PRNGKey(seed), OBS_DIM, A, cfg)
    last = p["g"]["layers"][-1]
    p["g"]["layers"][-1] = {"w": last["w"] * g_gain, "b": last["b"] * g_gain}
    return p


def _batch(seed, n=64):
    k = jax.random.split(jax.random.PRNGKey(seed), 5)
    return Transition(
        obs=jax.random.normal(k[0], (n, OBS_DIM)) * 2,
        action=jax.random.randint(k[1], (n,), 0, A),
        reward=jax.random.normal(k[2], (n,)),
        next_obs=jax.random.normal(k[3], (n, OBS_DIM)) * 2,
        terminal=jax.random.uniform(k[4], (n,)) < 0.2,
    )


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _assert_trees_close(a, b, **tol):
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        np.testing.assert_allclose(x, y, **tol)


# ---- tau = 0: Q-learning ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_tau_zero_admits_everything(seed):
    p = _params(seed, g_gain=20.0)  # whatever G says
    obs = _batch(seed).obs
    ok = admitted(p["g"], obs, 0.0)
    assert ok.shape == (obs.shape[0], A) and bool(ok.all())
    # while a positive tau does filter for this G (so the check above could fail)
    assert not bool(admitted(p["g"], obs, 0.3).all())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tau_zero_paper_target_is_dqn_max(seed):
    p, t = _params(seed, g_gain=20.0), _params(seed + 10)
    batch = _batch(seed)
    got = bcq_next_value(0.0, "paper")(p, t, batch)
    np.testing.assert_allclose(got, max_next(p["q"], t["q"], batch), rtol=1e-6)


def test_tau_zero_double_target_is_double_dqn():
    p, t = _params(0, g_gain=20.0), _params(7)
    batch = _batch(0)
    a = jnp.argmax(apply_mlp(p["q"], batch.next_obs), -1)
    want = jnp.take_along_axis(apply_mlp(t["q"], batch.next_obs), a[:, None], -1)[:, 0]
    np.testing.assert_allclose(bcq_next_value(0.0, "double")(p, t, batch), want, rtol=1e-6)


def test_tau_zero_act_is_argmax_q():
    p = _params(3, g_gain=20.0)
    obs = _batch(3).obs
    np.testing.assert_array_equal(
        bcq_act(p["q"], p["g"], obs, 0.0), jnp.argmax(apply_mlp(p["q"], obs), -1)
    )


def test_tau_zero_bcq_update_moves_q_exactly_as_dqn():
    """The imitation loss only touches G, so BCQ's Q steps are DQN's steps."""
    p = _params(4)
    batch = _batch(4, n=16)
    opt = optax.adam(1e-2)
    bcq_step = jax.jit(partial(
        q_update, optimizer=opt, gamma=0.9, target_every=2,
        next_value=bcq_next_value(0.0, "paper"), extra_loss=imitation_loss(1e-2), q_fn=_q_of,
    ))
    dqn_step = jax.jit(partial(q_update, optimizer=opt, gamma=0.9, target_every=2))
    bcq, dqn = init_qstate(p, opt), init_qstate(p["q"], opt)
    for _ in range(3):  # across a target sync
        bcq, m_bcq = bcq_step(bcq, batch)
        dqn, m_dqn = dqn_step(dqn, batch)
        _assert_trees_close(bcq.params["q"], dqn.params, rtol=1e-6, atol=1e-7)
        _assert_trees_close(bcq.target["q"], dqn.target, rtol=1e-6, atol=1e-7)
        assert float(m_bcq["td"]) == pytest.approx(float(m_dqn["td"]), rel=1e-5)
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(dqn.params), _leaves(p["q"]),
                                                          strict=True))
    # G was trained by the imitation loss (and only by it: DQN has no G)
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(bcq.params["g"]),
                                                          _leaves(p["g"]), strict=True))


def test_tau_zero_train_epoch_matches_dqn_update():
    """make_bcq_trainer itself: one batch per epoch, same Q step as a DQN q_update."""
    cfg = BCQConfig(hidden=(16,), batch_size=16, tau=0.0, lr=1e-2, gamma=0.9, target_every=1,
                    huber=False)
    init, train_epoch = make_bcq_trainer(cfg)
    p = init_bcq(jax.random.PRNGKey(5), OBS_DIM, A, cfg)
    batch = _batch(5, n=16)
    key = jax.random.PRNGKey(0)
    qs, _ = train_epoch(init(p), batch, key)
    # the epoch's one batch is the 16 rows shuffled by the epoch key; Adam's first step is
    # about lr * sign(grad), so feed DQN the same order to avoid flips of near-zero gradients
    perm = jax.random.permutation(key, 16)
    shuffled = jax.tree_util.tree_map(lambda x: x[perm], batch)
    opt = optax.adam(cfg.lr)
    dqn, _ = jax.jit(partial(q_update, optimizer=opt, gamma=0.9, target_every=1))(
        init_qstate(p["q"], opt), shuffled
    )
    _assert_trees_close(qs.params["q"], dqn.params, rtol=1e-5, atol=1e-6)
    _assert_trees_close(qs.target["q"], dqn.params, rtol=1e-5, atol=1e-6)  # synced
    assert int(qs.updates) == 1


# ---- tau = 1: cloning ------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tau_one_admits_only_argmax_g(seed):
    p = _params(seed)
    obs = _batch(seed).obs
    g_best = np.asarray(jnp.argmax(apply_mlp(p["g"], obs), -1))
    ok = np.asarray(admitted(p["g"], obs, 1.0))
    np.testing.assert_array_equal(ok, np.arange(A)[None, :] == g_best[:, None])
    np.testing.assert_array_equal(bcq_act(p["q"], p["g"], obs, 1.0), g_best)
    # Q does not get a say: its own argmax differs somewhere (so the check could fail)
    assert (np.asarray(jnp.argmax(apply_mlp(p["q"], obs), -1)) != g_best).any()


def _rule_dataset(rep=4):
    """Every free cell of an 8 x 8 grid, acting by a fixed rule: right if x < 4 else down."""
    goal = np.array([6, 6])
    xs, ys = np.meshgrid(np.arange(1, 7), np.arange(1, 7), indexing="ij")
    pos = np.stack([xs.ravel(), ys.ravel()], 1)

    def obs_of(q):
        d = np.abs(q - goal).sum(-1)
        return np.concatenate([q, (1.0 / (d + 1.0))[:, None]], 1)

    act = np.where(pos[:, 0] < 4, 0, 2)
    nxt = pos + MOVES[act]
    out = ((nxt < 1) | (nxt > 6)).any(1)
    nxt = np.where(out[:, None], pos, nxt)
    d = np.abs(nxt - goal).sum(-1)
    n = len(pos) * rep
    arrays = {
        "obs": np.tile(obs_of(pos), (rep, 1)),
        "actions": np.tile(act, rep),
        "rewards": np.tile(np.where(out, -10.0, 1.0 / (d + 1.0)), rep),
        "next_obs": np.tile(obs_of(nxt), (rep, 1)),
        "terminals": np.tile(out | (d == 0), rep),
        "truncations": np.zeros(n, bool),
        "agent": np.zeros(n),
        "episode": np.arange(n),
        "step": np.zeros(n),
    }
    return Dataset(arrays, {"num_actions": A, "obs_scale": [8.0, 8.0, 1.0]})


def _train(cfg, ds, epochs, seed=0):
    init, train_epoch = make_bcq_trainer(cfg)
    qs = init(init_bcq(jax.random.PRNGKey(seed), ds.obs_dim, ds.num_actions, cfg, ds.obs_scale))
    data = dataset_transitions(ds)
    for k in jax.random.split(jax.random.PRNGKey(seed + 1), epochs):
        qs, metrics = train_epoch(qs, data, k)
    return qs, metrics


def test_tau_one_training_clones_the_data_behavior():
    ds = _rule_dataset()
    cfg = BCQConfig(hidden=(32,), batch_size=16, tau=1.0, lr=3e-3)
    qs, metrics = _train(cfg, ds, epochs=60)
    acts = np.asarray(bcq_act(qs.params["q"], qs.params["g"], jnp.asarray(ds["obs"]), 1.0))
    assert (acts == ds["actions"]).mean() >= 0.95
    assert float(metrics["imitation_nll"]) < 0.5
    assert np.isfinite(float(metrics["loss"]))


# ---- intermediate tau ------------------------------------------------------------------------


def _hand_admitted(g, obs, tau):
    p = np.asarray(jax.nn.softmax(apply_mlp(g, obs), -1), np.float64)
    return p / p.max(-1, keepdims=True) >= tau


@pytest.mark.parametrize("tau", [0.1, 0.3, 0.7])
def test_admitted_is_the_probability_ratio_filter(tau):
    p = _params(6, g_gain=5.0)
    obs = _batch(6, n=256).obs
    ok = np.asarray(admitted(p["g"], obs, tau))
    hand = _hand_admitted(p["g"], obs, tau)
    assert (ok == hand).mean() > 0.99  # only rounding at the threshold may differ
    assert ok.any(-1).all()  # argmax G is always admitted
    # a larger tau admits a subset
    tighter = np.asarray(admitted(p["g"], obs, min(1.0, tau + 0.2)))
    assert not (tighter & ~ok).any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bcq_act_picks_only_admitted_actions(seed):
    p = _params(seed, g_gain=5.0)
    obs = _batch(seed, n=256).obs
    ok = np.asarray(admitted(p["g"], obs, 0.3))
    acts = np.asarray(bcq_act(p["q"], p["g"], obs, 0.3))
    assert ok[np.arange(len(acts)), acts].all()
    q = np.where(ok, np.asarray(apply_mlp(p["q"], obs)), -np.inf)
    np.testing.assert_array_equal(acts, q.argmax(-1))  # the best admitted Q
    # the filter matters for these params: unconstrained argmax Q is not always admitted
    assert (acts != np.asarray(jnp.argmax(apply_mlp(p["q"], obs), -1))).any()


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_and_double_targets_use_only_admitted_actions(seed):
    tau = 0.3
    p, t = _params(seed, g_gain=5.0), _params(seed + 20)
    batch = _batch(seed, n=256)
    ok = np.asarray(admitted(p["g"], batch.next_obs, tau))
    tq = np.asarray(apply_mlp(t["q"], batch.next_obs))
    qq = np.asarray(apply_mlp(p["q"], batch.next_obs))
    paper = np.asarray(bcq_next_value(tau, "paper")(p, t, batch))
    double = np.asarray(bcq_next_value(tau, "double")(p, t, batch))
    rows = np.arange(len(paper))
    np.testing.assert_allclose(paper, np.where(ok, tq, -np.inf).max(-1), rtol=1e-6)
    a_double = np.where(ok, qq, -np.inf).argmax(-1)
    assert ok[rows, a_double].all()
    np.testing.assert_allclose(double, tq[rows, a_double], rtol=1e-6)
    assert (paper > NEG / 2).all() and (double > NEG / 2).all()  # never the "excluded" value
    assert (paper >= double - 1e-6).all()
    assert not np.allclose(paper, double)  # the two targets differ in general
    assert (paper < tq.max(-1) - 1e-6).any()  # and the filter matters for the paper target


# ---- training mechanics and config -----------------------------------------------------------


@pytest.fixture(scope="module")
def trainer():
    cfg = BCQConfig(hidden=(16,), batch_size=16)
    init, train_epoch = make_bcq_trainer(cfg)
    p = init_bcq(jax.random.PRNGKey(0), OBS_DIM, A, cfg)
    return init, train_epoch, p


def test_train_epoch_is_deterministic_for_a_key(trainer):
    init, train_epoch, p = trainer
    data = _batch(9, n=80)
    a, ma = train_epoch(init(p), data, jax.random.PRNGKey(3))
    b, mb = train_epoch(init(p), data, jax.random.PRNGKey(3))
    c, _ = train_epoch(init(p), data, jax.random.PRNGKey(4))
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert {k: float(v) for k, v in ma.items()} == {k: float(v) for k, v in mb.items()}
    assert int(a.updates) == 80 // 16
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(a.params), _leaves(c.params),
                                                          strict=True))
    assert set(ma) >= {"loss", "q", "td", "imitation_nll"}


def test_train_epoch_rejects_data_smaller_than_a_batch(trainer):
    init, train_epoch, p = trainer
    with pytest.raises(InputError):
        train_epoch(init(p), _batch(0, n=8), jax.random.PRNGKey(0))


@pytest.mark.parametrize(
    "bad", [dict(tau=1.5), dict(tau=-0.1), dict(target="mean"), dict(batch_size=0),
            dict(lr=0.0), dict(hidden=())]
)
def test_bcq_config_validation(bad):
    cfg = BCQConfig(**bad)
    with pytest.raises(InputError):
        cfg.validate()
    with pytest.raises(InputError):
        make_bcq_trainer(cfg)


def test_bcq_config_defaults_validate():
    """The limits of tau (0: Q-learning, 1: cloning) and the double target are valid configs
    that build a trainer (the refusals are the test above)."""
    for cfg in (BCQConfig(), BCQConfig(tau=0.0), BCQConfig(tau=1.0, target="double")):
        assert cfg.validate() is None
        init, train_epoch = make_bcq_trainer(cfg)
        assert callable(init) and callable(train_epoch)
