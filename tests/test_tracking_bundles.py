"""The searchers of OTTO's source-tracking world on a robot (planner bundles): the numpy runtime
(mbmarl.deploy.tracking_runtime) flies the compiled infotaxis, space-aware infotaxis and
belief-value searchers' missions on a small world, two agents fusing each other's records over
a link that loses half the messages (the same steps and successes), the fusion's known answers,
the lookahead's values are the compiled ones, and a bundle or a model that does not fit its
world is one line, exit 2, nothing written."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hostile import refused
from test_policy_bundle import _retamper

from mbmarl import cli
from mbmarl.algos import belief_value as BV
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.algos.belief_value_config import BeliefValueConfig
from mbmarl.core import loop
from mbmarl.core.rollout import run_trials
from mbmarl.deploy.planner_export import export_planner_bundle
from mbmarl.deploy.policy_bundle import PolicyBundle
from mbmarl.deploy.simulate_policy import fly_policy
from mbmarl.envs.source_tracking import SourceTrackingEnv
from mbmarl.support.names import BELIEF_VALUE, TRACKING_INFOTAXIS

AGENTS, STEPS, TRIALS, P = 2, 60, 4, 0.5
WORLD = ["--env", "source-tracking", "--lambda-over-dx", "1", "--R-dt", "1"]


class _Spec:
    def to_dict(self):
        return {"env": "source-tracking", "note": "a test's world"}


@pytest.fixture(scope="module")
def env():  # 2-D, 19 x 19 (OTTO's autoset for lambda/dx 1, R dt 1), 3 hit values
    return SourceTrackingEnv(AGENTS, ndim=2, lambda_over_dx=1.0, R_dt=1.0, max_steps=STEPS)


@pytest.fixture(scope="module")
def model(env, tmp_path_factory):
    """A small value network with spread weights (an untrained one values every belief alike,
    so its moves tie to within float32's rounding)."""
    p = BV.init_value(jax.random.PRNGKey(3), env, (16, 8))
    p = {"scale": p["scale"], "layers": [{"w": 3.0 * ly["w"], "b": ly["b"]}
                                         for ly in p["layers"]]}
    path = tmp_path_factory.mktemp("model") / "v.npz"
    BV.save_model(path, p, env)
    return str(path)


def _compiled(env, name, cfg):
    if name == BELIEF_VALUE:
        return BV.value_controller(BV.load_model(cfg.model, env), env, p=P,
                                   before_hit=cfg.before_hit, after_found=cfg.after_found)
    return T.tracking_controller(T.build_model(env, cfg), P)


@pytest.mark.parametrize("name, space_aware", [(TRACKING_INFOTAXIS, False),
                                               (TRACKING_INFOTAXIS, True),
                                               (BELIEF_VALUE, "value"),
                                               (BELIEF_VALUE, "space-aware")],
                         ids=[TRACKING_INFOTAXIS, "space-aware", BELIEF_VALUE,
                              f"{BELIEF_VALUE}, space-aware before a hit and once found"])
def test_numpy_flies_the_compiled_searchers_missions(env, model, tmp_path, name, space_aware):
    # for the belief-value searcher, space_aware is its before_hit and after_found
    cfg = (BeliefValueConfig(model=model, before_hit=space_aware, after_found=space_aware)
           if name == BELIEF_VALUE else T.TrackingInfotaxisConfig(space_aware=space_aware))
    r = run_trials(env, env.default_params(), _compiled(env, name, cfg),
                   loop.phase_key(0, "evaluate"), TRIALS, STEPS)
    export_planner_bundle(name, env, _Spec(), cfg, tmp_path / "b", P, {"source": "test"})
    m = fly_policy(PolicyBundle.load(tmp_path / "b"), env, TRIALS, P, seed=0)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
    assert len(np.unique(np.asarray(r.steps))) > 2  # the agents did different things


def test_fusing_records_known_answers(env):
    """Its own record alone is the one-record update; a teammate's record multiplies in its
    likelihood; a sender on the source takes all the mass; a stopped one says nothing; the
    numpy agent fuses the same."""
    from mbmarl.deploy.planner_export import tracking_constants
    from mbmarl.deploy.tracking_runtime import TrackingAgent, check_constants
    from mbmarl.envs.source_tracking import FOUND, STOPPED

    m = T.build_model(env)
    b0 = T.initial_belief(m)
    x = jnp.asarray([[3, 4], [10, 12]])
    one = T.update(m, b0, x[0], 1)
    both = np.asarray(one) * np.asarray(env.likelihood(m.table, x[1])[2])
    cases = [((1, 0), [True, False], one), ((1, 2), [True, True], both / both.sum()),
             ((1, STOPPED), [True, True], one)]
    for h, arrived, want in cases:
        got = T.fuse(m, b0, x, jnp.asarray(h), jnp.asarray(arrived))
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-9)
    got = np.asarray(T.fuse(m, b0, x, jnp.asarray((1, FOUND)), jnp.asarray([True, True])))
    assert got[10, 12] == 1.0 and got.sum() == 1.0
    agent = TrackingAgent(*check_constants(*tracking_constants(TRACKING_INFOTAXIS, env, None),
                                           "test"), index=0, num_agents=2)
    agent.belief = np.asarray(b0)
    agent.receive(1, [10, 12, 0, 2])
    agent.decide([3, 4, 0, 1])
    np.testing.assert_allclose(agent.belief, both / both.sum(), rtol=1e-5, atol=1e-9)
    agent.receive(1, [10, 12, 0, FOUND])
    agent.decide([3, 5, 0, 0])
    assert agent.belief[10, 12] == 1.0 and agent.belief.sum() == 1.0


def test_the_lookahead_gives_the_compiled_values(env, model):
    """Q of every move on a peaked random belief, the agent inside and at a wall."""
    from mbmarl.deploy.planner_export import tracking_constants
    from mbmarl.deploy.tracking_runtime import TrackingAgent, check_constants

    agent = TrackingAgent(*check_constants(*tracking_constants(
        BELIEF_VALUE, env, BeliefValueConfig(model=model)), "test"))
    m, params = T.build_model(env), BV.load_model(model, env)
    b = np.random.default_rng(0).random((env.Ngrid,) * 2).astype(np.float32) ** 8
    for x in ((5, 7), (0, 3), (18, 18)):
        agent.belief = b / b.sum()
        want = np.asarray(BV.lookahead(m, params, jnp.asarray(agent.belief), jnp.asarray(x)))
        got = agent._lookahead(np.array(x))
        assert np.isinf(got).tolist() == np.isinf(want).tolist()
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-5)


def test_before_a_hit_it_moves_as_space_aware_infotaxis_then_by_the_network(env, model):
    """``before_hit = "space-aware"``: an agent that has heard nothing yet (a first reading of
    0, p 1: no teammate's record) takes space-aware infotaxis's move on its belief; the agent
    whose first reading is a hit, and every agent once a hit reached it, the network's. The
    default is the network from the first step."""
    params = BV.load_model(model, env)
    ctl = {bh: BV.value_controller(params, env, p=1.0, before_hit=bh)
           for bh in ("value", "space-aware")}
    aware = T.tracking_controller(T.build_model(env, T.TrackingInfotaxisConfig(True)), 1.0)
    c = env.Ngrid // 2
    first = jnp.array([[c, c, 0, 1], [c, c, 0, 0]], jnp.float32)  # agent 1 read 0
    acts = {}
    for name, k in (*ctl.items(), ("aware", aware)):
        s = k.init(jax.random.PRNGKey(0), first)
        acts[name], s = k.act(jax.random.PRNGKey(1), s, first)
        if name != "aware":  # then both read a hit one cell further on
            later = first.at[:, 0].add(1.0).at[:, 3].set(1.0)
            acts[name + " later"], _ = k.act(jax.random.PRNGKey(2), s, later)
    v, sa, heur = (np.asarray(acts[k]) for k in ("value", "space-aware", "aware"))
    assert sa[1] == heur[1] != v[1] and sa[0] == v[0]  # the network and the heuristic differ
    np.testing.assert_array_equal(acts["space-aware later"], acts["value later"])


def test_once_a_teammate_found_the_source_it_walks_there(env, model):
    """``after_found = "space-aware"``: the record of a teammate on the source puts the
    belief on that cell; the agent then takes space-aware infotaxis's move (towards it) where
    the network, which never met that belief away from the source, takes another."""
    params = BV.load_model(model, env)
    c = env.Ngrid // 2
    obs = jnp.array([[c + 3, c, 0, -1], [c, c, 0, 1]], jnp.float32)  # agent 0 on the source
    acts = {}
    for after in ("value", "space-aware"):
        k = BV.value_controller(params, env, p=0.0, after_found=after)
        acts[after] = np.asarray(k.act(jax.random.PRNGKey(1), k.init(None, obs), obs)[0])
    assert acts["space-aware"][1] == 1 != acts["value"][1]  # +x: one of the shortest paths


def test_export_and_simulate_from_the_command_line(model, tmp_path, capsys):
    b = tmp_path / "b"
    assert cli.main(["export", "searcher", BELIEF_VALUE, *WORLD, "--set", f"model={model}",
                     "--out", str(b), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["algorithm"] == BELIEF_VALUE
    assert cli.main(["deploy", "simulate", str(b), "--missions", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert out["algorithm"] == BELIEF_VALUE and out["missions"] == 2
    assert out["ms_per_decision"] > 0


def test_a_model_or_a_world_that_does_not_fit_is_one_line(env, model, tmp_path, capsys):
    out = str(tmp_path / "b")
    refused(["export", "searcher", BELIEF_VALUE, *WORLD, "--out", out], tmp_path, capsys,
            "needs its trained value network")
    refused(["export", "searcher", BELIEF_VALUE, "--env", "source-tracking", "--set",
             f"model={model}", "--out", out], tmp_path, capsys,
            "the network reads 1369 cells", "5329 cells")
    refused(["export", "searcher", TRACKING_INFOTAXIS, "--env", "plume", "--out", out],
            tmp_path, capsys, "needs hits", "--env source-tracking")


@pytest.mark.parametrize("edit, needle", [
    (dict(edit_weights=lambda a: a.update({"belief-value/value/layers/0/w":
                                           a["belief-value/value/layers/0/w"][:100]})),
     "value/layers/0 must be w [1369, 'H']"),
    (dict(edit_meta=lambda m: m["planner"].update(Ngrid=21)), "table must be an array"),
    (dict(edit_meta=lambda m: m["planner"].update(value=False)), "settings say value = false"),
    (dict(edit_weights=lambda a: a.update({"belief-value/table":
                                           2 * a["belief-value/table"]})),
     "probabilities in [0, 1]"),
    (dict(edit_weights=lambda a: a.update({"belief-value/moves":
                                           -a["belief-value/moves"]})), "unit steps"),
    (dict(edit_meta=lambda m: m["planner"].update(before_hit=TRACKING_INFOTAXIS)),
     "before_hit must be one of value, space-aware"),
    (dict(edit_meta=lambda m: m["planner"].update(after_found=None)),
     "after_found must be one of value, space-aware"),
], ids=["network-size", "grid", "value-flag", "table", "moves", "before-hit", "after-found"])
def test_a_tampered_bundle_is_one_line(env, model, tmp_path, capsys, edit, needle):
    b = tmp_path / "b"
    export_planner_bundle(BELIEF_VALUE, env, _Spec(), BeliefValueConfig(model=model), b, P,
                          {"source": "test"})
    _retamper(b, **edit)
    refused(["deploy", "simulate", str(b), "--missions", "1"], tmp_path, capsys, needle)


def test_a_state_outside_the_world_is_refused(env, tmp_path):
    from mbmarl.deploy.bundle_files import BundleError

    export_planner_bundle(TRACKING_INFOTAXIS, env, _Spec(), None, tmp_path / "b", P,
                          {"source": "test"})
    agent = PolicyBundle.load(tmp_path / "b").agent(0)
    with pytest.raises(ValueError, match="decide before start"):
        agent.decide([9, 9, 0, 1])
    assert 0 <= agent.start([9, 9, 0, 1]) < 4
    for state, needle in (([19, 9, 0, 1], "outside the grid"), ([9, 9, 0, 3], "outside 0..2"),
                          ([9, 9, 0, -1], "on the source has nothing to decide"),
                          ([9, 9, 0, np.nan], "NaN")):
        with pytest.raises(BundleError, match=needle):
            agent.decide(state)
