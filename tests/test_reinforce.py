"""Decentralized REINFORCE: network heads, the loss, compiled training (shapes, determinism,
vmap over seeds), learning on an easy grid, greedy controller, the loop kit's driver."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.registry import REINFORCE
from mbmarl.algos.reinforce import (
    ReinforceConfig,
    apply_net,
    controller,
    discounted_returns,
    init_agents,
    init_net,
    make_reinforce,
    reinforce_loss,
)
from mbmarl.core import loop
from mbmarl.core.metrics import METRIC_KEYS
from mbmarl.core.rollout import rollout
from mbmarl.envs.grid import GridEnv
from mbmarl.support.errors import InputError

AGENTS, MAX_STEPS, EPISODES = 2, 30, 3
SMALL = ReinforceConfig(hidden=16)


@pytest.fixture(scope="module")
def env():
    return GridEnv(num_agents=AGENTS, size=8, max_steps=MAX_STEPS)


@pytest.fixture(scope="module")
def compiled(env):
    """One jitted run_chunk for the module (an eager one recompiles its scan on every call)."""
    init, run_chunk = make_reinforce(env, env.default_params(), SMALL)
    return init, jax.jit(run_chunk)


def _keys(seed, count=EPISODES):
    return jax.random.split(jax.random.PRNGKey(seed), count)


def _close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_two_heads_on_one_shared_layer(env, compiled):
    shapes = jax.eval_shape(lambda k: init_agents(k, env, ReinforceConfig()), jax.random.PRNGKey(0))
    assert set(shapes) == {"scale", "shared", "policy", "value"}
    d, a = env.obs_dim, env.num_actions
    assert shapes["shared"]["w"].shape == (AGENTS, d, 256)
    assert shapes["shared"]["b"].shape == (AGENTS, 256)
    assert shapes["policy"]["w"].shape == (AGENTS, 256, a)
    assert shapes["value"]["w"].shape == (AGENTS, 256, 1)
    params = compiled[0](jax.random.PRNGKey(0)).params
    np.testing.assert_allclose(params["scale"][0], env.obs_scale())
    # each agent has its own weights
    assert not np.allclose(params["shared"]["w"][0], params["shared"]["w"][1])
    logits, value = apply_net(jax.tree_util.tree_map(lambda x: x[0], params), jnp.ones((5, d)))
    assert logits.shape == (5, a) and value.shape == (5,)


def test_heads_read_the_shared_layer():
    """Both heads change when only the shared layer changes; each head only moves its output."""
    p = init_net(jax.random.PRNGKey(1), 3, 4, hidden=8)
    obs = jnp.array([[0.3, -0.2, 0.5]])
    logits, value = apply_net(p, obs)
    q = {**p, "shared": {"w": p["shared"]["w"] * 2.0, "b": p["shared"]["b"] + 0.5}}
    logits2, value2 = apply_net(q, obs)
    assert not np.allclose(logits, logits2) and not np.allclose(value, value2)
    r = {**p, "value": {"w": p["value"]["w"], "b": p["value"]["b"] + 1.0}}
    logits3, value3 = apply_net(r, obs)
    np.testing.assert_array_equal(logits, logits3)
    assert not np.allclose(value, value3)


def test_discounted_returns():
    g = discounted_returns(jnp.array([1.0, 0.0, 2.0, 0.0]), 0.5)
    np.testing.assert_allclose(g, [1.5, 1.0, 2.0, 0.0])


def _one_agent_batch(reward):
    obs = jnp.tile(jnp.array([[0.2, 0.4, 0.1]]), (4, 1))
    actions = jnp.zeros(4, jnp.int32)
    rewards = jnp.full(4, reward)
    mask = jnp.array([True, True, True, False])
    return obs, actions, rewards, mask


@pytest.mark.parametrize("reward, sign", [(1.0, 1), (-1.0, -1)])
def test_policy_gradient_sign(reward, sign):
    """A gradient step on a good (bad) episode makes its action more (less) likely."""
    cfg = ReinforceConfig(hidden=8, value_coef=0.0)
    p = init_net(jax.random.PRNGKey(2), 3, 4, hidden=8)
    # a zero value head, so the advantage is exactly the return
    p = {**p, "value": jax.tree_util.tree_map(jnp.zeros_like, p["value"])}
    obs, actions, rewards, mask = _one_agent_batch(reward)
    grads, _ = jax.grad(reinforce_loss, has_aux=True)(p, obs, actions, rewards, mask, cfg)
    stepped = jax.tree_util.tree_map(lambda x, g: x - 0.05 * g, p, grads)
    before = jax.nn.softmax(apply_net(p, obs[:1])[0])[0, 0]
    after = jax.nn.softmax(apply_net(stepped, obs[:1])[0])[0, 0]
    assert sign * (after - before) > 0


def test_frozen_steps_are_masked_out():
    cfg = ReinforceConfig(hidden=8)
    p = init_net(jax.random.PRNGKey(3), 3, 4, hidden=8)
    obs, actions, rewards, mask = _one_agent_batch(1.0)
    g_masked = jax.grad(reinforce_loss, has_aux=True)(p, obs, actions, rewards, mask, cfg)[0]
    # change everything at the masked step: no effect
    obs2 = obs.at[3].set(9.0)
    actions2 = actions.at[3].set(2)
    rewards2 = rewards.at[3].set(100.0)
    g2 = jax.grad(reinforce_loss, has_aux=True)(p, obs2, actions2, rewards2, mask, cfg)[0]
    _close(g_masked, g2)
    # and the same as the 3 active steps alone
    g3 = jax.grad(reinforce_loss, has_aux=True)(
        p, obs[:3], actions[:3], rewards[:3], mask[:3], cfg
    )[0]
    _close(g_masked, g3)


def test_metrics_shapes_and_update(env, compiled):
    init, run_chunk = compiled
    carry0 = init(jax.random.PRNGKey(0))
    carry, m = run_chunk(carry0, _keys(1))
    losses = {"policy_loss", "value_loss", "entropy"}  # of each episode's update (TensorBoard)
    assert set(m) == set(METRIC_KEYS) | losses
    assert all(m[k].shape == (EPISODES,) for k in losses)
    assert np.all(np.asarray(m["value_loss"]) >= 0)
    entropy = np.asarray(m["entropy"])
    assert np.all((entropy > 0) & (entropy <= np.log(env.num_actions) + 1e-6))
    assert m["avg_reward"].shape == (EPISODES,)
    assert m["success_any"].shape == (EPISODES,)
    assert m["success"].shape == (EPISODES, AGENTS)
    assert m["steps_to_find"].shape == (EPISODES,)
    assert m["episode_length"].shape == (EPISODES,)
    assert np.all(np.asarray(m["episode_length"]) <= MAX_STEPS)
    assert int(carry.episodes) == EPISODES
    for a in range(AGENTS):  # every agent learned something
        assert not np.allclose(carry.params["shared"]["w"][a], carry0.params["shared"]["w"][a])


def test_deterministic(compiled):
    init, run_chunk = compiled
    out1 = run_chunk(init(jax.random.PRNGKey(0)), _keys(1))
    out2 = run_chunk(init(jax.random.PRNGKey(0)), _keys(1))
    jax.tree_util.tree_map(np.testing.assert_array_equal, out1, out2)
    out3 = run_chunk(init(jax.random.PRNGKey(5)), _keys(6))
    assert not np.allclose(out1[0].params["shared"]["w"], out3[0].params["shared"]["w"])


def test_vmap_over_seeds_matches_separate_runs(compiled):
    init, run_chunk = compiled
    init_keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(7)])
    ep_keys = jnp.stack([_keys(1), _keys(8)])
    carry_v, m_v = jax.jit(jax.vmap(lambda c, k: run_chunk(c, k)))(
        jax.vmap(lambda k: init(k))(init_keys), ep_keys
    )
    for s in range(2):
        carry_s, m_s = run_chunk(init(init_keys[s]), ep_keys[s])
        _close(jax.tree_util.tree_map(lambda x, s=s: x[s], (carry_v, m_v)), (carry_s, m_s))


def test_learns_easy_grid():
    """6 x 6 grid, goal bottom-right, starts top-left: moving right/down pays, walls cost -10.
    Paper defaults (256 units, lr 1e-3); two seeds trained at once with vmap."""
    env = GridEnv(num_agents=2, size=6, max_steps=20)
    init, run_chunk = make_reinforce(env, env.default_params(), ReinforceConfig())
    seeds = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    keys = jnp.stack([_keys(10, 200), _keys(11, 200)])
    _, m = jax.jit(jax.vmap(lambda c, k: run_chunk(c, k)))(jax.vmap(lambda k: init(k))(seeds), keys)
    r = np.asarray(m["avg_reward"])
    first, last = r[:, :50].mean(1), r[:, -50:].mean(1)
    print("first 50", first, "last 50", last)
    assert np.all(last > first + 0.5), (first, last)


def test_controller_is_greedy(env, compiled):
    init, _ = compiled
    carry = init(jax.random.PRNGKey(0))
    ctl = controller(carry.params)
    obs, _ = env.reset(jax.random.PRNGKey(1), env.default_params())
    actions, _ = ctl.act(jax.random.PRNGKey(2), ctl.init(jax.random.PRNGKey(3), obs), obs)
    logits, _ = jax.vmap(apply_net)(carry.params, obs)
    np.testing.assert_array_equal(actions, np.argmax(logits, -1))
    res = rollout(env, env.default_params(), controller(carry.params), jax.random.PRNGKey(4), 10)
    assert res.returns.shape == (AGENTS,)


def test_drive_chunks_and_progress(env, compiled):
    init, run_chunk = compiled
    calls = []
    keys = jnp.stack([loop.phase_key(3, "online", REINFORCE)])
    carry, m = loop.drive(
        init,
        run_chunk,
        keys,
        4,
        2,
        None,
        progress=lambda done, total, part: calls.append((done, total, part["avg_reward"].shape)),
    )
    assert calls == [(2, 4, (1, 2)), (4, 4, (1, 2))]
    assert isinstance(m["avg_reward"], np.ndarray) and m["avg_reward"].shape == (1, 4)
    assert m["success"].shape == (1, 4, AGENTS)
    np.testing.assert_array_equal(carry.episodes, [4])


def test_bad_config():
    with pytest.raises(InputError, match="lr"):
        ReinforceConfig(lr=0.0).validate()
    with pytest.raises(InputError, match="gamma"):
        make_reinforce(GridEnv(num_agents=1, size=6), None, ReinforceConfig(gamma=1.5))


def test_stopping_when_every_agent_is_done_changes_nothing(env, monkeypatch):
    """Episodes stop after the segment in which every agent is done; the zero rows of the
    steps not run are masked out of the loss, so the networks are those of running to
    max_steps."""
    runs = {}
    for seg in (0, 5):
        monkeypatch.setattr(loop, "segment", lambda steps, block=1, s=seg: s)
        init, run_chunk = make_reinforce(env, env.default_params(), SMALL)
        runs[seg] = jax.jit(run_chunk)(init(jax.random.PRNGKey(1)), _keys(4, 8))
    (full, mf), (early, me) = runs[0], runs[5]
    assert (np.asarray(mf["episode_length"]) < MAX_STEPS - 5).any()  # some episodes end early
    jax.tree_util.tree_map(np.testing.assert_array_equal, full, early)
    for k in mf:
        np.testing.assert_array_equal(mf[k], me[k])
