"""The selector's candidates (issue 35, ours): any registered controller that acts per agent,
each with its own state, chosen by ``selector.behaviors``; the default is the paper's (the BCQ
behaviors) and gives exactly the actions of before."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos import registry
from mbmarl.algos.candidates import candidate_set
from mbmarl.algos.gradient import gradient_ascent, random_walk
from mbmarl.algos.registry import BCQ, GRADIENT, INFOTAXIS, RANDOM, Algorithm
from mbmarl.algos.selector import (
    SelectorConfig,
    behavior_actions,
    make_mbmarl,
    mbmarl_controller,
    pick_init,
    pick_next,
)
from mbmarl.algos.switching import random_switch_controller
from mbmarl.core.inputs import RunInputs
from mbmarl.core.nets import init_mlp
from mbmarl.core.rollout import Controller, run_trials
from mbmarl.envs import GridEnv, PlumeEnv
from mbmarl.support.errors import InputError

P = 0.5


def _behaviors(d, a, n=3):
    ks = jax.random.split(jax.random.PRNGKey(0), n + 1)
    q = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[init_mlp(k, [d, 8, a]) for k in ks[:n]])
    g = init_mlp(ks[n], [d, 8, a])
    return {"q": q, "g": g, BCQ: g, "tau": jnp.float32(0.3), "score": jnp.arange(n) * 1.0}


def _selectors(n, d, k, seed=1):
    return jax.vmap(lambda key: init_mlp(key, [n * d, 8, k]))(
        jax.random.split(jax.random.PRNGKey(seed), n))


def _forced(sel, picks):
    """Selectors whose greedy pick is ``picks[i]`` for agent i, whatever they read."""
    last = sel["layers"][-1]
    k = last["b"].shape[-1]
    bias = jnp.where(jax.nn.one_hot(jnp.asarray(picks), k) > 0, 10.0, 0.0)
    layers = [*sel["layers"][:-1], {"w": jnp.zeros_like(last["w"]), "b": bias}]
    return {**sel, "layers": layers}


def _old_mbmarl_controller(sel_params, beh, interval, p, epsilon=0.0):
    """The controller before issue 35, as it was written (the BCQ behaviors only)."""
    def init(key, obs):
        return pick_init(key, sel_params, obs, epsilon), jnp.zeros((), bool)

    def act(key, cs, obs):
        ps, started = cs
        ps = jax.lax.cond(started, lambda: pick_next(key, ps, obs, sel_params, epsilon, p,
                                                     interval), lambda: ps)
        return behavior_actions(beh, ps.behavior, obs), (ps, jnp.ones((), bool))

    return Controller(init, act)


def _same(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_the_default_candidates_act_exactly_as_the_selector_did_before():
    env = GridEnv(num_agents=3, size=6, max_steps=20)
    params, beh = env.default_params(), _behaviors(env.obs_dim, env.num_actions)
    sel = _selectors(3, env.obs_dim, 3)
    cfg = SelectorConfig(switch_interval=3)
    assert cfg.behaviors == ("behaviors",)
    runs = [run_trials(env, params, ctl, jax.random.PRNGKey(5), 8, 20, True) for ctl in (
        mbmarl_controller(sel, beh, cfg, P, epsilon=0.3),
        _old_mbmarl_controller(sel, beh, 3, P, epsilon=0.3))]
    _same(runs[0][:4], runs[1][:4])
    # the config writes and hashes as before: no new key at the default
    assert "behaviors" not in SelectorConfig().to_dict()
    assert "behaviors" in SelectorConfig(behaviors=(GRADIENT,)).to_dict()


@pytest.fixture(scope="module")
def plume(small_field):
    return PlumeEnv(small_field, num_agents=2, max_steps=12)


def _keyed(ctl, j):
    """``ctl`` drawing from ``fold_in(key, j)``: as the j-th candidate with state draws."""
    return Controller(lambda k, o: ctl.init(jax.random.fold_in(k, j), o),
                      lambda k, s, o: ctl.act(jax.random.fold_in(k, j), s, o))


def _steps(env, ctl, key, steps):
    """Step ``ctl`` by hand as the compiled episode does: ``(init key, [(obs, actions, state,
    act key)])``."""
    params = env.default_params()
    k_reset, k_init, k_run, _ = jax.random.split(key, 4)
    obs, state = env.reset(k_reset, params)
    cs = ctl.init(k_init, obs)
    out, act, step = [], jax.jit(ctl.act), jax.jit(env.step)
    for k in jax.random.split(k_run, steps):
        k_act, k_env, _ = jax.random.split(k, 3)
        a, cs = act(k_act, cs, obs)
        out.append((obs, a, cs, k_act))
        obs, state, *_ = step(k_env, state, a, params)
    return k_init, out


def test_a_selector_forced_to_pick_k_gives_each_agent_candidate_ks_actions(plume):
    env = plume
    cfg = SelectorConfig(switch_interval=2, behaviors=(GRADIENT, RANDOM))
    sel = _selectors(2, env.obs_dim, 2)
    good, bad = gradient_ascent(env.num_actions), random_walk(env.num_actions)
    good_act = jax.jit(good.act)
    # every agent on candidate 0: gradient ascent's own episodes, trial by trial
    ctl = mbmarl_controller(_forced(sel, [0, 0]), None, cfg, P, env=env)
    runs = [run_trials(env, env.default_params(), c, jax.random.PRNGKey(7), 4, 12, True)
            for c in (ctl, _keyed(good, 0))]
    _same(runs[0][:4], runs[1][:4])
    # agent 0 on gradient ascent, agent 1 on the random walk, at every step
    ctl = mbmarl_controller(_forced(sel, [0, 1]), None, cfg, P, env=env)
    k_init, steps = _steps(env, ctl, jax.random.PRNGKey(3), 12)
    mine = good.init(jax.random.fold_in(k_init, 0), steps[0][0])
    for obs, a, cs, k_act in steps:
        ga, mine = good_act(jax.random.fold_in(k_act, 0), mine, obs)
        ra, _ = bad.act(jax.random.fold_in(k_act, 1), (), obs)
        assert list(np.asarray(cs[0].behavior)) == [0, 1]
        assert int(a[0]) == int(ga[0]) and int(a[1]) == int(ra[1])
        _same(cs[2][0], mine)


def test_each_candidate_keeps_its_own_state_while_another_acts(plume):
    env = plume
    good, bad = gradient_ascent(env.num_actions), random_walk(env.num_actions)
    cfg = SelectorConfig(switch_interval=2, behaviors=(RANDOM, GRADIENT))
    sel = _forced(_selectors(2, env.obs_dim, 2), [0, 0])  # both agents follow the random walk
    ctl = mbmarl_controller(sel, None, cfg, P, env=env)
    k_init, steps = _steps(env, ctl, jax.random.PRNGKey(9), 12)
    obs0 = steps[0][0]
    mine = good.init(jax.random.fold_in(k_init, 1), obs0)  # gradient's own state, by hand
    good_act = jax.jit(good.act)
    for obs, a, cs, k_act in steps:
        _, mine = good_act(jax.random.fold_in(k_act, 1), mine, obs)
        wa, _ = bad.act(jax.random.fold_in(k_act, 0), (), obs)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(wa))  # the walk acts
        _same(cs[2][1], mine)  # and gradient ascent read every step all the same
        np.testing.assert_array_equal(np.asarray(cs[2][1].last_pos), np.asarray(obs[:, :3]))
    assert not np.array_equal(np.asarray(steps[-1][0][:, :3]), np.asarray(obs0[:, :3]))


def test_random_switching_and_training_pick_among_the_same_candidates(plume):
    env = plume
    beh = _behaviors(env.obs_dim, env.num_actions)
    cfg = SelectorConfig(switch_interval=3, hidden=(8,), batch_size=8, buffer_size=100,
                         behaviors=(GRADIENT, "behaviors", BCQ))
    cands = candidate_set(cfg.behaviors, beh, P, env)
    assert cands.labels == (GRADIENT, "behavior 0", "behavior 1", "behavior 2", BCQ)
    ctl = random_switch_controller(beh, 3, cands)
    res = run_trials(env, env.default_params(), ctl, jax.random.PRNGKey(2), 4, 12)
    assert res.success.shape == (4, 2)
    init, run_chunk = make_mbmarl(env, env.default_params(), cfg)
    inputs = RunInputs(beh, jnp.float32(P))
    carry = init(jax.random.PRNGKey(0), inputs)
    assert carry.sel.params["layers"][-1]["b"].shape == (2, 5)  # one output per candidate
    carry, m = jax.jit(run_chunk)(carry, jax.random.split(jax.random.PRNGKey(1), 2), inputs)
    assert np.isfinite(np.asarray(m["avg_reward"])).all() and int(carry.buf.size.min()) > 0


@pytest.fixture
def walker():
    """A registered controller that acts per agent (always the first move), and one that
    does not say it can."""
    act = Controller(lambda k, o: (), lambda k, s, o: (jnp.zeros(o.shape[0], jnp.int32), s))
    recs = [Algorithm(name="test-walker", summary="t", controller=lambda *a: act,
                      default=False, per_agent=True),
            Algorithm(name="test-team", summary="t", controller=lambda *a: act, default=False)]
    for r in recs:
        registry.register(r)
    yield act
    for r in recs:
        registry.unregister(r.name)


def test_any_registered_controller_that_acts_per_agent_is_a_candidate(plume, walker):
    cands = candidate_set(("test-walker", RANDOM), None, P, plume)
    acts, _ = cands.act(jax.random.PRNGKey(0), cands.init(jax.random.PRNGKey(1), None),
                        jnp.zeros((2, plume.obs_dim)))
    assert acts.shape == (2, 2) and not np.asarray(acts[0]).any()
    with pytest.raises(InputError, match="cannot act per agent"):
        candidate_set(("test-team",), None, P, plume)


@pytest.mark.parametrize("value, needle", [
    ("[]", "is empty"),
    ("[gradient, gradient]", "more than once"),
    ("[behaviors, magic]", "'magic' is not a registered controller"),
    ("[mbmarl]", "cannot act per agent"),
    ("[random-switch]", "cannot act per agent"),
    ("[behaviors, recurrent]", "learns online"),
    ("[gradient]", "needs concentration"),  # the grid reads no concentration
])
def test_bad_candidates_give_one_line_exit_2_and_write_nothing(value, needle, tmp_path, capsys):
    rc = cli.main(["run", "--runs-dir", str(tmp_path), "--env", "grid", "--agents", "2",
                   "--set", f"selector.behaviors={value}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0], err
    assert not any(tmp_path.iterdir())


def test_the_run_config_gives_candidates_the_runs_sections():
    from mbmarl.pipeline.run_config import RunConfig, resolve

    cfg = resolve(overrides=["selector.behaviors=[behaviors, infotaxis]",
                             "infotaxis.space_aware=false"])
    sel = cfg.sections["selector"]
    assert dict(sel.sections)[INFOTAXIS].space_aware is False and sel.sequential
    back = RunConfig.from_dict(cfg.to_dict())
    assert back.sections["selector"] == sel and back.to_dict() == cfg.to_dict()
    with pytest.raises(InputError, match="unknown option 'selector.sections'"):
        resolve(overrides=["selector.sections=[1]"])
