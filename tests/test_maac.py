"""MAAC (MADDPG under lossy communication): networks, action mapping, compiled training (shapes,
determinism, vmap over seeds), isolated agents never update, greedy controller."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.maac import (
    MAACConfig,
    actor_forward,
    controller,
    discrete_move,
    init_agents,
    make_maac,
    ou_step,
    rotate,
)
from mbmarl.algos.registry import MAAC
from mbmarl.core import loop
from mbmarl.core.comm import CommConfig, CommState, selector_inputs
from mbmarl.core.inputs import RunInputs
from mbmarl.core.metrics import METRIC_KEYS
from mbmarl.core.rollout import rollout
from mbmarl.envs.grid import GridEnv
from mbmarl.support.errors import InputError

AGENTS, MAX_STEPS, EPISODES = 2, 30, 3
SMALL = MAACConfig(
    actor_hidden=(16,),
    critic_hidden=(16, 16),
    buffer_size=500,
    batch_size=8,
    learning_starts=8,
    train_every=1,
)
NETS = ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt")


@pytest.fixture(scope="module")
def env():
    return GridEnv(num_agents=AGENTS, size=8, max_steps=MAX_STEPS)


@pytest.fixture(scope="module")
def compiled(env):
    """One compiled pair serves every p (p is a runtime input, traced under jit)."""
    init, run_chunk = make_maac(env, env.default_params(), SMALL)
    return init, jax.jit(run_chunk)


@pytest.fixture(scope="module")
def runs(compiled):
    init, run_chunk = compiled
    carry0 = init(jax.random.PRNGKey(0), _inputs(0.0))
    out = {p: run_chunk(carry0, _keys(1), _inputs(p)) for p in (0.0, 1.0)}
    return carry0, out


def _keys(seed, count=EPISODES):
    return jax.random.split(jax.random.PRNGKey(seed), count)


def _inputs(p):
    return RunInputs(comm_loss=jnp.float32(p))


def _drive(env, cfg, episodes, chunk, p, seed=0):
    """Train one seed with the loop kit's driver (leading seed axis of 1)."""
    init, run_chunk = make_maac(env, env.default_params(), cfg)
    keys = jnp.stack([loop.phase_key(seed, "online", MAAC)])
    inputs = RunInputs(comm_loss=jnp.full(1, p, jnp.float32))
    return loop.drive(init, run_chunk, keys, episodes, chunk, inputs)


def _close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_network_shapes(env):
    shapes = jax.eval_shape(lambda k: init_agents(k, env, MAACConfig()), jax.random.PRNGKey(0))
    actor, critic = shapes
    d, a, n = env.obs_dim, env.num_actions, AGENTS
    assert [lay["w"].shape for lay in actor["layers"]] == [(n, d, 256), (n, 256, a)]
    assert [lay["w"].shape for lay in critic["layers"]] == [
        (n, n * (d + a), 256),
        (n, 256, 256),
        (n, 256, 1),
    ]


def test_actor_output_in_unit_box(runs):
    actor = jax.tree_util.tree_map(lambda x: x[0], runs[0].actor)
    obs = jax.random.normal(jax.random.PRNGKey(1), (200, 3)) * 1e4
    out = actor_forward(actor, obs)
    assert out.shape == (200, 4)
    assert np.all(np.abs(np.asarray(out)) <= 1.0)
    assert np.abs(np.asarray(out)).max() > 0.99  # tanh saturates on huge inputs


def test_move_is_argmax_of_actor_output_plus_noise():
    out = jnp.array([[0.9, 0.1, -0.5, 0.0], [0.2, 0.3, 0.1, -1.0]])
    noise = jnp.array([[-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.0]])
    np.testing.assert_array_equal(discrete_move(out, noise), [1, 2])
    np.testing.assert_array_equal(discrete_move(out, 0.0), [0, 1])


def test_ou_noise():
    x = jnp.zeros((3, 4))
    np.testing.assert_array_equal(ou_step(jax.random.PRNGKey(0), x, 0.15, 0.0), x)
    y = ou_step(jax.random.PRNGKey(0), jnp.ones((3, 4)), 0.15, 0.0)
    np.testing.assert_allclose(y, 0.85)  # mean reversion towards 0
    z = jax.lax.fori_loop(
        0, 60, lambda i, z: ou_step(jax.random.PRNGKey(i), z, 0.15, 0.2), jnp.zeros((2000, 1))
    )
    # stationary std sigma / sqrt(1 - (1 - theta)^2) ~ 0.38
    assert 0.33 < float(z.std()) < 0.43


def test_views_put_own_entry_first():
    last = jnp.arange(3 * 3 * 2, dtype=jnp.float32).reshape(3, 3, 2)
    np.testing.assert_array_equal(rotate(last), selector_inputs(CommState(last, None)))
    np.testing.assert_array_equal(
        rotate(last)[1], np.concatenate([last[1, 1], last[1, 2], last[1, 0]])
    )


def test_metrics_shapes(runs):
    _, out = runs
    _, m = out[0.0]
    losses = {"critic_loss", "actor_loss", "q_values"}  # on a minibatch at each end
    assert set(m) == set(METRIC_KEYS) | losses
    # NaN until some agent's buffer holds a minibatch (a buffer never shrinks), then finite
    nan = np.isnan(np.asarray(m["critic_loss"]))
    assert nan.sum() < EPISODES and not (np.diff(nan.astype(int)) > 0).any()
    for k in losses:
        assert m[k].shape == (EPISODES,) and np.array_equal(np.isnan(m[k]), nan)
    assert np.all(np.asarray(m["critic_loss"])[~nan] >= 0)
    assert m["avg_reward"].shape == (EPISODES,)
    assert m["success"].shape == (EPISODES, AGENTS)
    assert m["episode_length"].shape == (EPISODES,)
    assert np.all(np.asarray(m["episode_length"]) <= MAX_STEPS)


def test_p0_updates_every_agent(runs):
    carry0, out = runs
    carry, _ = out[0.0]
    assert np.all(np.asarray(carry.updates) > 0)
    for a in range(AGENTS):
        for name in ("actor", "critic", "target_actor", "target_critic"):
            w0 = getattr(carry0, name)["layers"][0]["w"][a]
            assert not np.allclose(getattr(carry, name)["layers"][0]["w"][a], w0), name
    # one update per stored (active) step from the one that fills the warm-up on
    np.testing.assert_array_equal(carry.updates, carry.buf.size - SMALL.learning_starts + 1)


def test_p1_isolated_agents_never_update(runs):
    """p = 1: no message ever arrives, every agent is always isolated: nothing changes."""
    carry0, out = runs
    carry, _ = out[1.0]
    np.testing.assert_array_equal(carry.updates, 0)
    for name in NETS:
        jax.tree_util.tree_map(
            np.testing.assert_array_equal, getattr(carry, name), getattr(carry0, name)
        )
    assert np.all(np.asarray(carry.buf.size) > 0)  # experience is still stored


def test_deterministic(compiled, runs):
    init, run_chunk = compiled
    _, out = runs
    again = run_chunk(init(jax.random.PRNGKey(0), _inputs(0.0)), _keys(1), _inputs(0.0))
    jax.tree_util.tree_map(np.testing.assert_array_equal, again, out[0.0])


@pytest.mark.slow  # three compiled trainings compared: about 20 s
def test_vmap_over_seeds_matches_separate_runs(compiled):
    """Seeds and p batched together; (the batched carry is stacked from two inits, sparing a
    compile of vmap(init), which is as pure as init)."""
    init, run_chunk = compiled
    ps = (0.0, 0.5)
    # seed 8 keeps both agents of the p = 0.5 run past the warm-up within EPISODES episodes
    carries = [
        init(jax.random.PRNGKey(0), _inputs(ps[0])),
        init(jax.random.PRNGKey(8), _inputs(ps[1])),
    ]
    ep_keys = jnp.stack([_keys(1), _keys(9)])
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *carries)
    inputs = RunInputs(comm_loss=jnp.array(ps, jnp.float32))
    carry_v, m_v = jax.jit(jax.vmap(run_chunk))(stacked, ep_keys, inputs)
    for s in range(2):
        carry_s, m_s = run_chunk(carries[s], ep_keys[s], _inputs(ps[s]))
        _close(jax.tree_util.tree_map(lambda x, s=s: x[s], (carry_v, m_v)), (carry_s, m_s))
    # p = 0.5 with two agents: isolated at about half of the steps, no update there
    eligible = np.asarray(carry_v.buf.size[1]) - SMALL.learning_starts + 1
    assert np.all(np.asarray(carry_v.updates[1]) < eligible), (carry_v.updates, eligible)
    assert np.all(np.asarray(carry_v.updates[1]) > 0)


def test_controller_is_greedy(env, runs):
    carry, _ = runs
    ctl = controller(carry.actor)
    obs, _ = env.reset(jax.random.PRNGKey(1), env.default_params())
    actions, _ = ctl.act(jax.random.PRNGKey(2), ctl.init(jax.random.PRNGKey(3), obs), obs)
    out = jax.vmap(actor_forward)(carry.actor, obs)
    np.testing.assert_array_equal(actions, np.argmax(out, -1))
    res = rollout(env, env.default_params(), controller(carry.actor), jax.random.PRNGKey(4), 10)
    assert res.returns.shape == (AGENTS,)


def _tiny(**kw) -> MAACConfig:
    """Updates from the first step on a 2-transition batch: every update is countable."""
    base = dict(
        actor_hidden=(8,), critic_hidden=(8, 8), buffer_size=100, batch_size=2, learning_starts=0
    )
    return MAACConfig(**base, **kw)


def test_train_single_agent_is_never_isolated():
    env = GridEnv(num_agents=1, size=6, max_steps=20)
    cfg = _tiny(train_every=1)
    carry, m = _drive(env, cfg, episodes=2, chunk=2, p=1.0)
    assert m["avg_reward"].shape == (1, 2) and isinstance(m["avg_reward"], np.ndarray)
    assert carry.updates.shape == (1, 1)
    assert int(carry.updates[0, 0]) > 0


def test_bad_parameters(env):
    with pytest.raises(InputError, match="tau"):
        MAACConfig(tau=0.0).validate()
    with pytest.raises(InputError, match="buffer_size"):
        make_maac(env, env.default_params(), MAACConfig(batch_size=10, buffer_size=5))
    with pytest.raises(InputError, match="batch_size"):
        MAACConfig(batch_size=0).validate()
    # p is a runtime input now; the [comm] section rejects an impossible one
    with pytest.raises(InputError, match="loss"):
        CommConfig(loss=1.5).validate()
    with pytest.raises(InputError, match="loss"):
        CommConfig(loss=-0.1).validate()
    CommConfig(loss=1.0).validate()


@pytest.mark.slow  # training until it learns: about 40 s on a fresh clone
def test_maac_learns_to_stay_on_a_tiny_grid():
    """Untrained, the greedy actor walks into the wall (about -10 per episode); after 300
    episodes it stays on the grid collecting the distance reward, on every seed."""
    from mbmarl.core import loop
    from mbmarl.core.rollout import run_trials

    env = GridEnv(num_agents=1, size=6, max_steps=20)
    cfg = MAACConfig(
        actor_hidden=(32,),
        critic_hidden=(32, 32),
        buffer_size=5000,
        batch_size=32,
        learning_starts=64,
        train_every=1,
    )
    init, run_chunk = make_maac(env, env.default_params(), cfg)
    keys = jnp.stack([loop.phase_key(s, "online", MAAC) for s in (0, 1)])
    inputs = RunInputs(comm_loss=jnp.zeros(2))
    carries, m = loop.drive(init, run_chunk, keys, 300, 50, inputs)
    assert (m["avg_reward"][:, -50:].mean(1) > m["avg_reward"][:, :50].mean(1) + 2).all()
    k_init = jax.vmap(lambda k: loop.run_keys(k, 1)[0])(keys)
    untrained = jax.vmap(init)(k_init, inputs).actor

    def greedy_return(actor):
        res = run_trials(
            env, env.default_params(), controller(actor), jax.random.PRNGKey(9), 50, 20
        )
        return float(np.mean(res.returns))

    for i in range(2):
        before = greedy_return(loop.unstack(untrained, i))
        after = greedy_return(loop.unstack(carries.actor, i))
        assert after > before + 5, (i, before, after)


def test_stopping_when_every_agent_is_done_changes_nothing(env, monkeypatch):
    """Episodes stop after the segment in which every agent is done; networks, buffers and
    metrics are those of running every block to max_steps (floats to a rounding); train_every
    spaces the updates."""
    cfg = replace(SMALL, train_every=3)
    runs = {}
    for seg in (0, 6):
        monkeypatch.setattr(loop, "segment", lambda steps, block=1, s=seg: s)
        init, run_chunk = make_maac(env, env.default_params(), cfg)
        runs[seg] = jax.jit(run_chunk)(init(jax.random.PRNGKey(2), _inputs(0.5)), _keys(3, 6),
                                       _inputs(0.5))
    (full, mf), (early, me) = runs[0], runs[6]
    assert (np.asarray(mf["episode_length"]) < MAX_STEPS - 6).any()  # some episodes end early
    # train_every 3 spaces the updates: every step would give one per stored step from the
    # warm-up on (test_p0_updates_every_agent), every third step a third of that
    every_step = np.asarray(full.buf.size) - cfg.learning_starts + 1
    updates = np.asarray(full.updates)
    assert np.all(updates > 0) and np.all(updates < every_step), (updates, every_step)
    assert np.all(updates <= every_step // 3 + 2), (updates, every_step)
    # the two programs differ, so XLA may fuse their float sums differently (a rounding apart
    # under the suite's compile settings); every count, index and action must match exactly
    jax.tree_util.tree_map(_same, full, early)
    for k in mf:
        _same(mf[k], me[k])


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if np.issubdtype(a.dtype, np.floating):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    else:
        np.testing.assert_array_equal(a, b)
