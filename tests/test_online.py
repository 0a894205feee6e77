"""Communication model, behavior selectors (eq. 3) and the MBMARL online loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.bcq import BCQConfig, init_bcq
from mbmarl.algos.registry import BCQ, MBMARL
from mbmarl.algos.resn import replicate_with_noise
from mbmarl.algos.selector import (
    SelectorConfig,
    SelTransition,
    behavior_actions,
    make_mbmarl,
    mbmarl_controller,
    pick_init,
    pick_next,
    sarsa_next,
    selector_epsilon,
    settings_of,
)
from mbmarl.core.comm import CommConfig, comm_init, comm_step, isolated, selector_inputs
from mbmarl.core.inputs import RunInputs
from mbmarl.core.nets import apply_mlp, init_mlp
from mbmarl.core.qlearn import max_next
from mbmarl.core.rollout import rollout
from mbmarl.envs import GridEnv
from mbmarl.support.errors import InputError


def _obs(key, n=3, d=4):
    return jax.random.normal(key, (n, d))


def test_perfect_communication_delivers_every_state():
    cs = comm_init(_obs(jax.random.PRNGKey(0)))
    for t in range(5):
        obs = _obs(jax.random.PRNGKey(t + 1))
        cs = comm_step(jax.random.PRNGKey(100 + t), cs, obs, 0.0)
        assert np.array_equal(cs.last, np.broadcast_to(obs[None], cs.last.shape))
        assert not isolated(cs).any()


def test_no_communication_keeps_start_states_but_own_state_is_current():
    start = _obs(jax.random.PRNGKey(0))
    cs = comm_init(start)
    for t in range(5):
        obs = _obs(jax.random.PRNGKey(t + 1))
        cs = comm_step(jax.random.PRNGKey(100 + t), cs, obs, 1.0)
        for i in range(3):
            for j in range(3):
                expect = obs[j] if i == j else start[j]
                np.testing.assert_array_equal(cs.last[i, j], expect)
        assert isolated(cs).all()


def test_loss_rate_matches_p_and_links_are_independent():
    n, p = 6, 0.3
    cs = comm_init(jnp.zeros((n, 2)))
    lost = []
    for t in range(400):
        cs = comm_step(jax.random.PRNGKey(t), cs, jnp.ones((n, 2)) * t, p)
        off = ~np.eye(n, dtype=bool)
        lost.append(~np.asarray(cs.received)[off])
    lost = np.array(lost)
    assert abs(lost.mean() - p) < 0.02
    # independence: the loss of link (0->1) tells nothing about link (0->2)
    a, b = lost[:, 0], lost[:, 1]
    assert abs(np.mean(a & b) - p * p) < 0.03


def test_selector_inputs_put_own_state_first_then_the_others_cyclically():
    obs = jnp.arange(3 * 2, dtype=jnp.float32).reshape(3, 2)
    x = np.asarray(selector_inputs(comm_init(obs)))
    assert x.shape == (3, 6)
    np.testing.assert_array_equal(x[1], np.concatenate([obs[1], obs[2], obs[0]]))


def test_epsilon_starts_at_0_9_decays_0_001_per_pick_and_stops_at_the_floor():
    cfg = SelectorConfig()
    st = settings_of(cfg, None)
    assert float(selector_epsilon(st, 0)) == pytest.approx(0.9)
    assert float(selector_epsilon(st, 100)) == pytest.approx(0.8)
    assert float(selector_epsilon(st, 850)) == pytest.approx(0.05)
    assert float(selector_epsilon(st, 10_000)) == pytest.approx(cfg.eps_floor)
    eps = np.asarray(selector_epsilon(st, jnp.arange(2000)))
    assert np.all(np.diff(eps) <= 0)


def test_sarsa_target_uses_the_next_selected_behavior_not_the_max():
    key = jax.random.PRNGKey(0)
    net = init_mlp(key, [4, 8, 3])
    x = jax.random.normal(key, (16, 4))
    nxt = jnp.zeros(16, jnp.int32)
    batch = SelTransition(x, nxt, jnp.zeros(16), x, jnp.zeros(16, bool), nxt)
    q = np.asarray(apply_mlp(net, x))
    np.testing.assert_allclose(sarsa_next(net, net, batch), q[:, 0], rtol=1e-6)
    np.testing.assert_allclose(max_next(net, net, batch), q.max(1), rtol=1e-6)


def test_switch_interval_holds_the_behavior_between_picks():
    cfg = SelectorConfig(switch_interval=4)
    n, d, nb = 2, 3, 3
    sel = jax.vmap(lambda k: init_mlp(k, [n * d, 8, nb]))(
        jax.random.split(jax.random.PRNGKey(0), n)
    )
    ps = pick_init(jax.random.PRNGKey(1), sel, jnp.zeros((n, d)), 1.0)
    seq = [np.asarray(ps.behavior)]
    for t in range(12):
        ps = pick_next(
            jax.random.PRNGKey(10 + t), ps, jnp.ones((n, d)) * t, sel, 1.0, 0.5, cfg.switch_interval
        )
        seq.append(np.asarray(ps.behavior))
    seq = np.array(seq)
    for start in (0, 4, 8):
        assert (seq[start : start + 4] == seq[start]).all()
    assert int(ps.picks) == 1 + 3
    assert len({tuple(r) for r in seq[::4]}) > 1  # epsilon = 1: the picks do change


@pytest.fixture(scope="module")
def tiny():
    env = GridEnv(num_agents=2, size=8, max_steps=30)
    net = init_bcq(
        jax.random.PRNGKey(0),
        env.obs_dim,
        env.num_actions,
        BCQConfig(hidden=(16,)),
        env.obs_scale(),
    )
    beh = {
        "q": replicate_with_noise(jax.random.PRNGKey(1), net["q"], 3),
        "g": net["g"],
        BCQ: net["q"],
        "tau": jnp.float32(0.3),
    }
    return env, env.default_params(), beh


def test_behavior_actions_gives_each_agent_its_own_behavior(tiny):
    env, params, beh = tiny
    obs, _ = env.reset(jax.random.PRNGKey(0), params)
    all_b = [
        np.asarray(behavior_actions(beh, jnp.full(2, b, jnp.int32), obs)) for b in range(3)
    ]
    mixed = np.asarray(behavior_actions(beh, jnp.array([2, 0], jnp.int32), obs))
    assert mixed[0] == all_b[2][0] and mixed[1] == all_b[0][1]


def test_online_training_is_deterministic_syncs_target_and_learns(tiny):
    env, params, beh = tiny
    cfg = SelectorConfig(
        hidden=(16,), batch_size=8, buffer_size=200, target_every=7, switch_interval=3
    )
    init, run_chunk = make_mbmarl(env, params, cfg)
    run_chunk = jax.jit(run_chunk)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    inputs = RunInputs(beh, jnp.float32(0.5))
    c0 = init(jax.random.PRNGKey(4), inputs)
    c1, m1 = run_chunk(c0, keys, inputs)
    c2, m2 = run_chunk(init(jax.random.PRNGKey(4), inputs), keys, inputs)
    for a, b in zip(
        jax.tree_util.tree_leaves(c1.sel.params),
        jax.tree_util.tree_leaves(c2.sel.params),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    assert m1["avg_reward"].shape == (3,) and m1["success"].shape == (3, 2)
    updates = np.asarray(c1.sel.updates)
    assert updates.max() > 0
    # what TensorBoard shows: the TD loss and mean Q on a minibatch, NaN before one is there
    td, q = np.asarray(m1["td_loss"]), np.asarray(m1["q_values"])
    assert np.isfinite(td[-1]) and td[-1] >= 0 and np.isfinite(q[-1])
    assert np.array_equal(np.isnan(td), np.isnan(q)) and not (np.diff(np.isnan(td)) > 0).any()
    # an agent trains only once its own buffer holds a batch
    size = np.asarray(c1.buf.size)
    assert ((updates > 0) == (size >= cfg.batch_size)).all()
    # one update per real step once the buffer holds a batch, none after an agent is done
    assert (size < cfg.buffer_size).all()  # nothing overwritten: size counts every step taken
    np.testing.assert_array_equal(updates, np.maximum(size - cfg.batch_size + 1, 0))
    assert (np.asarray(m1["success"]).sum() > 0) or (size < 3 * 30).any()  # some ended early
    changed = np.asarray(c1.sel.params["layers"][0]["w"]) != np.asarray(
        c0.sel.params["layers"][0]["w"]
    )
    assert changed.any()
    # the target equals the parameters right after a multiple of target_every updates
    for i in range(2):
        target_w = np.asarray(c1.sel.target["layers"][0]["w"][i])
        if updates[i] % cfg.target_every == 0:
            np.testing.assert_array_equal(target_w, np.asarray(c1.sel.params["layers"][0]["w"][i]))
        else:
            assert not np.array_equal(target_w, np.asarray(c1.sel.params["layers"][0]["w"][i]))
    assert float(m1["epsilon"][-1]) < 0.9


def test_controller_under_p0_sees_current_states_and_under_p1_only_start_states(tiny):
    env, params, beh = tiny
    n, d = env.num_agents, env.obs_dim
    sel = jax.vmap(lambda k: init_mlp(k, [n * d, 8, 3]))(jax.random.split(jax.random.PRNGKey(0), n))
    for p in (0.0, 1.0):
        ctl = mbmarl_controller(sel, beh, SelectorConfig(switch_interval=2), p)
        res = rollout(env, params, ctl, jax.random.PRNGKey(3), 10, record=True)
        obs0 = res.trajectory[0]
        # replay the controller to read its view after 10 steps
        key = jax.random.PRNGKey(3)
        k_reset, k_init, k_run, _ = jax.random.split(key, 4)  # as mbmarl.core.loop.run_episode
        obs, state = env.reset(k_reset, params)
        cs = ctl.init(k_init, obs)
        act, step = jax.jit(ctl.act), jax.jit(env.step)  # one compile each, not one per op
        for k in jax.random.split(k_run, 10):
            k_act, k_env, _ = jax.random.split(k, 3)
            a, cs = act(k_act, cs, obs)
            obs, state, *_ = step(k_env, state, a, params)
        view = np.asarray(cs[0].comm.last)
        last_seen = np.asarray(res.trajectory[-2])  # the obs the controller last acted on
        if p == 0.0:
            np.testing.assert_array_equal(view[0, 1], last_seen[1])
        else:
            np.testing.assert_array_equal(view[0, 1], np.asarray(obs0[1]))
            np.testing.assert_array_equal(view[0, 0], last_seen[0])


def test_selector_config_rejects_impossible_values():
    with pytest.raises(InputError, match="loss"):
        CommConfig(loss=1.5).validate()
    for kw in (
        {"switch_interval": 0},
        {"target": "nope"},
        {"batch_size": 64, "buffer_size": 10},
    ):
        with pytest.raises(InputError):
            SelectorConfig(**kw).validate()


def test_a_sweep_over_runtime_settings_is_one_program_equal_to_separate_runs(tiny):
    """Switch interval and epsilon schedule come in inputs.settings: two cells on the seed
    axis of one compiled drive give what two runs with those values compiled in give."""
    import dataclasses

    from mbmarl.algos import registry
    from mbmarl.core import loop
    from mbmarl.pipeline.phases import _trainer

    env, params, beh = tiny
    base = SelectorConfig(hidden=(16,), batch_size=8, buffer_size=200, target_every=7)
    cells = [dataclasses.replace(base, switch_interval=3, eps_decay=0.01),
             dataclasses.replace(base, switch_interval=7, eps_start=0.5, eps_floor=0.2)]
    algo = registry.get(MBMARL)
    assert _trainer(algo, env, cells[0]) is _trainer(algo, env, cells[1])  # one program
    init, run_chunk = _trainer(algo, env, cells[0])
    keys = jnp.stack([jax.random.PRNGKey(11), jax.random.PRNGKey(11)])
    settings = [{k: jnp.asarray(getattr(c, k)) for k in algo.runtime} for c in cells]
    inputs = loop.stack([RunInputs(beh, jnp.float32(0.5), st)
                         for st in settings])
    swept, m = loop.drive(init, run_chunk, keys, 4, 2, inputs)
    assert not np.array_equal(m["epsilon"][0], m["epsilon"][1])
    # the second cell alone (a row that read the first cell's settings would differ from it);
    # each cell compiled in costs a compile of its own
    for i, c in [(1, cells[1])]:
        alone_init, alone_chunk = make_mbmarl(env, params, c)
        one = RunInputs(beh, jnp.float32(0.5))
        carry, mi = loop.drive(alone_init, alone_chunk, keys[:1], 4, 2, loop.stack([one]))
        np.testing.assert_allclose(m["epsilon"][i], mi["epsilon"][0], rtol=1e-6)
        np.testing.assert_array_equal(m["success"][i], mi["success"][0])
        np.testing.assert_allclose(m["avg_reward"][i], mi["avg_reward"][0], rtol=1e-5)
        for a, b in zip(jax.tree_util.tree_leaves(loop.unstack(swept.sel.params, i)),
                        jax.tree_util.tree_leaves(loop.unstack(carry.sel.params, 0)), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_stopping_when_every_agent_is_done_changes_nothing(tiny, monkeypatch):
    """Episodes stop after the segment in which every agent is done; the trained selectors,
    buffers, epsilon and metrics are those of running every step to max_steps."""
    from mbmarl.core import loop

    env, params, beh = tiny
    cfg = SelectorConfig(hidden=(16,), batch_size=8, buffer_size=200, target_every=7,
                         switch_interval=2, eps_start=0.3)
    inputs = RunInputs(beh, jnp.float32(0.5))
    keys = jax.random.split(jax.random.PRNGKey(9), 4)
    runs = {}
    for seg in (0, 5):
        monkeypatch.setattr(loop, "segment", lambda steps, s=seg: s)
        init, run_chunk = make_mbmarl(env, params, cfg)
        runs[seg] = jax.jit(run_chunk)(init(jax.random.PRNGKey(4), inputs), keys, inputs)
    (full, mf), (early, me) = runs[0], runs[5]
    assert (np.asarray(mf["episode_length"]) < env.max_steps).any()  # some episodes end early
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(early),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    for k in mf:
        np.testing.assert_array_equal(mf[k], me[k])


@pytest.mark.slow  # two vmapped trainings compared: about 25 s
def test_seeds_stopping_together_under_the_named_axis_change_nothing(tiny):
    """Vmapped over the named seed axis (as the driver runs), the episode loop stops when every
    seed is done and a seed that finished first runs on: the same result as each seed's own
    stop (vmap without the name)."""
    from mbmarl.core import loop

    env, params, beh = tiny
    cfg = SelectorConfig(hidden=(16,), batch_size=8, buffer_size=200, switch_interval=2)
    one = RunInputs(beh, jnp.float32(0.5))
    inputs = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), one)
    init, run_chunk = make_mbmarl(env, params, cfg)
    carry = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(4)), inputs)
    keys = jnp.stack([jax.random.split(jax.random.PRNGKey(s), 3) for s in (9, 10)])
    named = jax.jit(jax.vmap(run_chunk, axis_name=loop.SEED_AXIS))(carry, keys, inputs)
    own = jax.jit(jax.vmap(run_chunk))(carry, keys, inputs)
    lengths = np.asarray(own[1]["episode_length"])
    assert (lengths[0] != lengths[1]).any()  # the seeds' episodes end at different steps
    jax.tree_util.tree_map(np.testing.assert_array_equal, named, own)


def test_segment_divides_the_episode_in_whole_blocks():
    from mbmarl.core.loop import segment

    assert segment(1000) == 50 and segment(30) == 30 and segment(97) == 1
    assert segment(1000, block=10) == 50 and segment(25, block=10) == 30  # 3 whole blocks


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), float("inf"), True, "0.5"])
def test_one_check_refuses_every_loss_that_is_no_probability(p):
    from mbmarl.core.comm import check_loss

    with pytest.raises(InputError, match=r"comm loss must be in \[0, 1\]"):
        check_loss(p)
    assert check_loss(0) == 0.0 and check_loss(1) == 1.0
