"""The replay buffer and the shared Q-learning core (loss, target, target sync, optimizer step)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mbmarl.core import buffer as rb
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.core.qlearn import Transition, init_qstate, max_next, q_update, td_loss

# ---- buffer ----------------------------------------------------------------------------------


def _items(values):
    """A batch of items: a scalar ``v`` and a vector ``[v, -v]`` per row (pytree of two)."""
    v = jnp.asarray(values, jnp.float32)
    return {"v": v, "vec": jnp.stack([v, -v], axis=1)}


def _empty(capacity):
    return rb.init({"v": jnp.zeros(()), "vec": jnp.zeros(2)}, capacity)


def test_init_shapes_and_counters():
    buf = _empty(6)
    assert buf.data["v"].shape == (6,) and buf.data["vec"].shape == (6, 2)
    assert int(buf.pos) == 0 and int(buf.size) == 0


def test_add_with_mask_skips_masked_rows():
    buf = rb.add(_empty(8), _items([1, 2, 3, 4, 5]), jnp.array([True, False, True, False, True]))
    assert int(buf.pos) == 3 and int(buf.size) == 3
    np.testing.assert_array_equal(buf.data["v"][:3], [1, 3, 5])
    np.testing.assert_array_equal(buf.data["vec"][:3], [[1, -1], [3, -3], [5, -5]])
    np.testing.assert_array_equal(buf.data["v"][3:], 0)  # nothing written past the kept rows
    # an all-False mask changes nothing
    same = rb.add(buf, _items([9, 9]), jnp.zeros(2, bool))
    assert int(same.pos) == 3 and int(same.size) == 3
    np.testing.assert_array_equal(same.data["v"], buf.data["v"])


def test_add_wraps_around_and_size_saturates():
    buf = rb.add(_empty(4), _items([1, 2, 3]))
    assert int(buf.pos) == 3 and int(buf.size) == 3
    buf = rb.add(buf, _items([4, 5, 6]))
    # 4 goes to slot 3, then 5 and 6 overwrite the oldest rows 0 and 1
    np.testing.assert_array_equal(buf.data["v"], [5, 6, 3, 4])
    assert int(buf.pos) == 2 and int(buf.size) == 4
    buf = rb.add(buf, _items([7, 8, 9]))
    np.testing.assert_array_equal(buf.data["v"], [9, 6, 7, 8])
    assert int(buf.pos) == 1 and int(buf.size) == 4  # stays at capacity


def test_masked_add_wraps_with_gaps():
    buf = rb.add(_empty(4), _items([1, 2, 3]))
    buf = rb.add(buf, _items([10, 11, 12, 13]), jnp.array([True, False, True, True]))
    np.testing.assert_array_equal(buf.data["v"], [12, 13, 3, 10])
    assert int(buf.pos) == 2 and int(buf.size) == 4


def test_add_is_jittable():
    add = jax.jit(rb.add)
    buf = add(_empty(5), _items([1, 2, 3]), jnp.array([False, True, True]))
    np.testing.assert_array_equal(buf.data["v"][:2], [2, 3])
    assert int(buf.size) == 2


def test_sample_returns_only_valid_rows():
    buf = rb.add(_empty(50), _items([1, 2, 3]))
    batch = rb.sample(buf, jax.random.PRNGKey(0), 300)
    assert batch["v"].shape == (300,) and batch["vec"].shape == (300, 2)
    values = np.asarray(batch["v"])
    assert set(values.tolist()) == {1.0, 2.0, 3.0}  # every valid row, never an empty slot
    np.testing.assert_array_equal(batch["vec"][:, 0], values)  # rows kept whole
    np.testing.assert_array_equal(batch["vec"][:, 1], -values)


def test_sample_after_wrap_uses_the_whole_buffer():
    buf = rb.add(rb.add(_empty(4), _items([1, 2, 3])), _items([4, 5, 6]))
    values = set(np.asarray(rb.sample(buf, jax.random.PRNGKey(1), 400)["v"]).tolist())
    assert values == {3.0, 4.0, 5.0, 6.0}


# ---- loss and target -------------------------------------------------------------------------


def _linear(w, b):
    """A one-layer 'MLP': Q(s) = s @ w + b on 1-dimensional observations."""
    return {
        "scale": jnp.ones(1, jnp.float32),
        "layers": [{"w": jnp.asarray(w, jnp.float32), "b": jnp.asarray(b, jnp.float32)}],
    }


# Q(s) = [s, 0.5 - s];  T(s) = [2 s, s]
Q_HAND = _linear([[1.0, -1.0]], [0.0, 0.5])
T_HAND = _linear([[2.0, 1.0]], [0.0, 0.0])
BATCH_HAND = Transition(
    obs=jnp.array([[1.0], [2.0], [3.0]]),
    action=jnp.array([0, 1, 0], jnp.int32),
    reward=jnp.array([1.0, -1.0, 0.5]),
    next_obs=jnp.array([[1.0], [-2.0], [-1.0]]),
    terminal=jnp.array([False, True, False]),
)


def _hand_errors(gamma):
    # row 0: q = Q(1)[0] = 1;     y = max(2, 1) = 2;    target = 1 + gamma * 2
    # row 1: q = Q(2)[1] = -1.5;  terminal:             target = -1
    # row 2: q = Q(3)[0] = 3;     y = max(-2, -1) = -1; target = 0.5 - gamma
    q = np.array([1.0, -1.5, 3.0])
    target = np.array([1.0 + gamma * 2.0, -1.0, 0.5 - gamma])
    return q, target, q - target


def test_max_next_is_max_of_target_network():
    np.testing.assert_allclose(max_next(Q_HAND, T_HAND, BATCH_HAND), [2.0, -2.0, -1.0])


@pytest.mark.parametrize("gamma", [0.9, 0.5])
def test_td_loss_hand_checked(gamma):
    q, target, err = _hand_errors(gamma)
    loss, metrics = td_loss(Q_HAND, T_HAND, BATCH_HAND, gamma, max_next)
    assert float(loss) == pytest.approx(0.5 * np.mean(err**2), rel=1e-6)
    assert float(metrics["q"]) == pytest.approx(q.mean(), rel=1e-6)
    assert float(metrics["td"]) == pytest.approx(np.abs(err).mean(), rel=1e-6)


def test_td_loss_huber_hand_checked():
    _, _, err = _hand_errors(0.9)
    a = np.abs(err)
    huber = np.where(a <= 1.0, 0.5 * a**2, a - 0.5)
    loss, _ = td_loss(Q_HAND, T_HAND, BATCH_HAND, 0.9, max_next, huber=True)
    assert float(loss) == pytest.approx(huber.mean(), rel=1e-6)


def test_td_loss_gradient_does_not_flow_through_the_target():
    # a next_value that reads the *online* params: its gradient must be cut
    def online_max(p, t, b):
        return apply_mlp(p, b.next_obs).max(-1)

    y = online_max(Q_HAND, T_HAND, BATCH_HAND)
    g1 = jax.grad(lambda p: td_loss(p, T_HAND, BATCH_HAND, 0.9, online_max)[0])(Q_HAND)
    g2 = jax.grad(lambda p: td_loss(p, T_HAND, BATCH_HAND, 0.9, lambda *_: y)[0])(Q_HAND)
    for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert float(jnp.abs(g1["layers"][0]["w"]).sum()) > 0


# ---- q_update --------------------------------------------------------------------------------


def _random_batch(key, n=16, obs_dim=3, num_actions=4):
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    return Transition(
        obs=jax.random.normal(k1, (n, obs_dim)),
        action=jax.random.randint(k2, (n,), 0, num_actions),
        reward=jax.random.normal(k3, (n,)),
        next_obs=jax.random.normal(k4, (n, obs_dim)),
        terminal=jax.random.uniform(k5, (n,)) < 0.2,
    )


@pytest.fixture(scope="module")
def small_q():
    return init_mlp(jax.random.PRNGKey(3), mlp_sizes(3, (16,), 4))


def _tree_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))


def test_q_update_syncs_target_exactly_every_target_every(small_q):
    every = 3
    opt = optax.adam(1e-2)
    step = jax.jit(partial(q_update, optimizer=opt, gamma=0.9, target_every=every))
    batch = _random_batch(jax.random.PRNGKey(0))
    qs = init_qstate(small_q, opt)
    assert _tree_equal(qs.target, small_q) and int(qs.updates) == 0
    old_target = qs.target
    for n in range(1, 3 * every + 1):
        prev_params = qs.params
        qs, metrics = step(qs, batch)
        assert int(qs.updates) == n
        assert not _tree_equal(qs.params, prev_params)  # a real gradient step
        assert np.isfinite(float(metrics["loss"]))
        if n % every == 0:
            assert _tree_equal(qs.target, qs.params)
            old_target = qs.target
        else:
            assert _tree_equal(qs.target, old_target)
            assert not _tree_equal(qs.target, qs.params)


def test_q_update_target_every_one_always_syncs(small_q):
    opt = optax.sgd(1e-2)
    qs = init_qstate(small_q, opt)
    batch = _random_batch(jax.random.PRNGKey(5))
    step = jax.jit(partial(q_update, optimizer=opt, gamma=0.9, target_every=1))
    for _ in range(2):
        qs, _ = step(qs, batch)
        assert _tree_equal(qs.target, qs.params)


def test_adam_steps_reduce_the_loss_on_a_fixed_batch(small_q):
    opt = optax.adam(1e-2)
    step = jax.jit(partial(q_update, optimizer=opt, gamma=0.9, target_every=10_000))
    batch = _random_batch(jax.random.PRNGKey(1))
    qs = init_qstate(small_q, opt)
    loss0 = float(td_loss(qs.params, qs.target, batch, 0.9, max_next)[0])
    for _ in range(60):
        qs, metrics = step(qs, batch)
    loss1 = float(td_loss(qs.params, qs.target, batch, 0.9, max_next)[0])
    assert loss1 < 0.5 * loss0
    # the reported loss is the loss before that step's update, so it also went down
    assert float(metrics["loss"]) < loss0


def test_q_update_extra_loss_is_added(small_q):
    opt = optax.sgd(0.0)
    qs = init_qstate(small_q, opt)
    batch = _random_batch(jax.random.PRNGKey(2))
    _, base = q_update(qs, batch, opt, gamma=0.9, target_every=5)
    _, more = q_update(
        qs, batch, opt, gamma=0.9, target_every=5,
        extra_loss=lambda p, b: (jnp.asarray(2.5), {"extra": jnp.asarray(1.0)}),
    )
    assert float(more["loss"]) == pytest.approx(float(base["loss"]) + 2.5, rel=1e-6)
    assert float(more["extra"]) == 1.0
