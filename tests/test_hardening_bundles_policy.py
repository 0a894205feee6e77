"""Issue 39, group C: policy bundles (the searchers with memory) and the sizes of a flight.

Their runtimes refuse bad numbers before those touch an agent's state (a NaN observation or
message, a sender out of range), their decisions must be finite and in range in every backend,
and every size a bundle sets (steps, agents, its belief) is estimated before anything is
allocated, counting what is allocated (the step draws: XLA's own figure of them)."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import onnx
import pytest
from hostile import refused
from onnx import helper, numpy_helper

from mbmarl.algos.belief_input import BeliefInputConfig, belief_encoder
from mbmarl.algos.recurrent import init_net
from mbmarl.algos.registry import BELIEF_INPUT, RECURRENT
from mbmarl.deploy import simulate, simulate_policy
from mbmarl.deploy.bundle_files import BundleError, bundle_hash, sha256_file
from mbmarl.deploy.onnx_graphs import recurrent_model
from mbmarl.deploy.policy_bundle import PolicyBundle
from mbmarl.deploy.policy_export import export_policy_bundle
from mbmarl.envs.registry import make_env
from mbmarl.fields.io import save_field
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run_config import RunConfig
from mbmarl.settings import limits

AGENTS = 3


@pytest.fixture(scope="module")
def made(tmp_path_factory, small_field):
    """Both policy bundles of a hand-made run on the small field (no training)."""
    root = tmp_path_factory.mktemp("hardening_policy")
    field = save_field(small_field, root / "small.npz")
    cfg = RunConfig.from_dict({"env": "plume", "field": str(field), "agents": AGENTS,
                               "max_steps": 20, "seeds": 1,
                               "algorithms": [RECURRENT, BELIEF_INPUT]})
    env = make_env(cfg.env_spec())
    folder = RunFolder(root / "run")
    folder.write_config(cfg, env.spec)
    enc = belief_encoder(env, BeliefInputConfig())
    key = jax.random.PRNGKey(0)
    folder.save_params(0, {
        RECURRENT: init_net(key, env.obs_dim, env.num_actions, 8,
                            np.asarray(env.obs_scale(), np.float32)),
        BELIEF_INPUT: init_net(key, enc.dim, env.num_actions, 8, enc.scale)})
    for algo in (RECURRENT, BELIEF_INPUT):
        export_policy_bundle(root / "run", root / algo, algo)
    return root


@pytest.fixture
def work(made, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for algo in (RECURRENT, BELIEF_INPUT):
        shutil.copytree(made / algo, tmp_path / algo)
    shutil.copy(made / "small.npz", tmp_path / "small.npz")
    return tmp_path


def _retamper(bundle, meta=None, weights=None):
    """Edit a bundle and make every hash consistent again (a forger's bundle)."""
    if weights:
        with np.load(bundle / "weights.npz") as z:
            arrays = dict(z)
        weights(arrays)
        np.savez(bundle / "weights.npz", **arrays)
    m = json.loads((bundle / "bundle.json").read_text())
    if meta:
        meta(m)
    m["files"] = {f: sha256_file(bundle / f) for f in m["files"]}
    m["hash"] = bundle_hash(m)
    (bundle / "bundle.json").write_text(json.dumps(m))


# ---- the numpy runtimes: numbers checked before they touch the state --------------------------


def test_a_nan_observation_is_refused_and_leaves_the_memory(made):
    agent = PolicyBundle.load(made / RECURRENT).agent()
    first = agent.start(np.ones(4))
    h = agent.h.copy()
    with pytest.raises(BundleError, match="own state holds NaN or inf"):
        agent.decide([1.0, np.nan, 1.0, 1.0])
    with pytest.raises(BundleError, match=r"own state must have shape \(4,\)"):
        agent.decide(np.ones((2, 4)))
    with pytest.raises(BundleError, match="own state holds NaN or inf"):
        agent.start(np.full(4, np.inf))
    np.testing.assert_array_equal(agent.h, h)
    assert agent.start(np.ones(4)) == first


@pytest.mark.parametrize("sender, state, needle", [
    (1, [1.0, 1.0, np.nan, 1.0], "the state received from agent 1 holds NaN or inf"),
    (1, [1.0, 1.0, 1.0], r"must have shape \(4,\)"),
    (99, np.ones(4), r"sender must be an agent index in 0\.\.2, got 99"),
    (-1, np.ones(4), "got -1"),
    (True, np.ones(4), "got True"),
    (0, np.ones(4), "received a message from itself"),
], ids=["nan", "shape", "99", "-1", "bool", "itself"])
def test_a_bad_message_never_reaches_the_belief(made, sender, state, needle):
    pb = PolicyBundle.load(made / BELIEF_INPUT)
    agent, fresh = pb.agent(0), pb.agent(0)
    with pytest.raises(BundleError, match=needle):
        agent.receive(sender, state)
    own = np.asarray([4.0, 6.0, 2.0, 0.1])
    assert agent.start(own) == fresh.start(own)  # the agent is as good as new
    np.testing.assert_array_equal(agent.encoder.logb, fresh.encoder.logb)
    with pytest.raises(BundleError, match="own state holds NaN or inf"):
        agent.decide([np.nan, 1.0, 1.0, 1.0])


def _overflow(a):
    a["policy/inp/w"] = np.full(a["policy/inp/w"].shape, 3e38)


@pytest.mark.parametrize("algo", [RECURRENT, BELIEF_INPUT])
def test_weights_that_overflow_give_no_decision(work, algo):
    _retamper(work / algo, weights=_overflow)
    agent = PolicyBundle.load(work / algo).agent()
    with pytest.raises(BundleError, match="weights.npz: policy: a decision of NaN or inf"):
        agent.start(np.asarray([4.0, 6.0, 2.0, 1.0]))


def test_a_negative_detection_range_is_refused(work, capsys):
    _retamper(work / BELIEF_INPUT, weights=lambda a: a.update({"belief/detect2": np.float32(-4)}))
    refused(["deploy", "simulate", BELIEF_INPUT, "--missions", "1"], work, capsys,
            "belief/detect2 must not be negative, got -4")


# ---- the simulator's backends -----------------------------------------------------------------


def _step(pb, backend):
    step = simulate_policy._gru_backend(pb, backend)
    n = 2
    return step(np.zeros((n, pb.meta["hidden"]), np.float32), np.ones((n, pb.obs_dim)),
                np.full(n, pb.num_actions, np.int64))


@pytest.mark.parametrize("backend, needle", [
    ("numpy", "weights.npz: policy: a decision of NaN or inf"),
    ("onnxruntime", "policy.onnx: a decision of NaN or inf"),
])
def test_both_backends_refuse_logits_that_overflow(work, backend, needle):
    b = work / RECURRENT
    pb = PolicyBundle.load(b)
    params = jax.tree_util.tree_map(np.asarray, pb.params)
    _overflow_params = {**params, "inp": {**params["inp"], "w": np.full_like(params["inp"]["w"],
                                                                           3e38)}}
    onnx.save(recurrent_model(_overflow_params), b / "policy.onnx")
    _retamper(b, weights=_overflow)
    with pytest.raises(BundleError, match=needle):
        _step(PolicyBundle.load(b), backend)


@pytest.mark.parametrize("value", [99, -5])
def test_an_onnx_policy_action_out_of_range_is_refused(work, value):
    b = work / RECURRENT
    m = onnx.load(b / "policy.onnx")
    out = next(n for n in m.graph.node if list(n.output) == ["action"])
    m.graph.initializer.extend([numpy_helper.from_array(np.asarray(0, np.int64), "zero"),
                                numpy_helper.from_array(np.asarray(value, np.int64), "bad")])
    m.graph.node.remove(out)
    m.graph.node.extend([helper.make_node("Mul", [out.input[0], "zero"], ["z"]),
                         helper.make_node("Add", ["z", "bad"], ["action"])])
    onnx.save(m, b / "policy.onnx")
    _retamper(b)
    with pytest.raises(BundleError, match=f"policy.onnx: action {value} outside 0..5"):
        _step(PolicyBundle.load(b), "onnxruntime")


def test_a_flown_overflow_is_one_line(work, capsys):
    _retamper(work / RECURRENT, weights=_overflow)
    refused(["deploy", "simulate", RECURRENT, "--missions", "1"], work, capsys,
            "weights.npz: policy: a decision of NaN or inf")


# ---- sizes: estimated before anything is allocated -------------------------------------------


@pytest.fixture
def no_flight(monkeypatch):
    """16 GiB of memory (an 8 GiB limit), and no mission may start."""
    def no_work(*a, **kw):
        raise AssertionError("missions flown before their size was checked")

    monkeypatch.setattr(limits, "machine_memory", lambda: 16 << 30)
    monkeypatch.setattr(simulate, "_launch", no_work)  # every flight's (fly_team's) launch


@pytest.mark.parametrize("algo", [RECURRENT, BELIEF_INPUT])
def test_a_bundle_of_many_steps_counts_its_step_draws(work, capsys, no_flight, algo):
    """3e7 steps of 3 agents: the links alone were the estimate (0.5 GB); the step keys and
    draws hold 5 GB a mission."""
    _retamper(work / algo, meta=lambda m: m["env_spec"].update(max_steps=30_000_000))
    refused(["deploy", "simulate", algo, "--missions", "2"], work, capsys,
            "2 missions of 3 agents over 30,000,000 steps", "GiB of memory")


def test_a_team_of_4096_counts_its_links(monkeypatch):
    """3 missions of 4096 agents over 10 steps: 1.3 GB was the estimate, 12 GB the draws."""
    monkeypatch.setattr(limits, "machine_memory", lambda: 16 << 30)
    with pytest.raises(Exception, match="3 missions of 4096 agents over 10 steps needs about 1"):
        simulate.check_flight(3, 4096, 10, 3, 8)


def test_steps_no_array_can_index_are_refused_whatever_the_memory(monkeypatch):
    monkeypatch.setattr(limits, "machine_memory", lambda: 1 << 50)
    with pytest.raises(Exception, match="more link and key draws than one array may hold"):
        simulate.check_flight(1, 2, 300_000_000, 4, 8)


@pytest.mark.parametrize("link, missions, steps, n", [
    ("pick", 2, 2000, 2), ("act", 1, 4, 1024), ("split", 1, 4, 1024)],
    ids=["mbmarl-long", "memory-many", "infotaxis-many"])
def test_the_step_draws_estimate_covers_what_xla_allocates(link, missions, steps, n):
    keys = simulate.mission_keys(0, missions)
    mem = simulate._step_draws.lower(keys, steps, n, 0.5, link).compile() \
        .memory_analysis()
    allocated = mem.temp_size_in_bytes + mem.output_size_in_bytes
    assert simulate.draws_bytes(missions, steps, n) >= allocated
    assert simulate.draws_bytes(missions, steps, n) < 4 * allocated + 4096  # not wildly over


def test_a_belief_config_too_large_for_the_field_is_refused_before_building(
        work, capsys, monkeypatch):
    """belief_spacing 1e-6 m over the field's box: exabytes of cells, never laid out."""
    import mbmarl.algos.belief_input as belief_input

    def no_build(*a, **kw):
        raise AssertionError("the belief was built before its size was checked")

    monkeypatch.setattr(belief_input, "encoder_constants", no_build)
    _retamper(work / BELIEF_INPUT, meta=lambda m: m["belief_config"].update(belief_spacing=1e-6))
    refused(["deploy", "simulate", BELIEF_INPUT, "--missions", "1", "--field", "small.npz"],
            work, capsys, "belief_config gives a belief of 27 hypotheses", "limit 2,000,000")
