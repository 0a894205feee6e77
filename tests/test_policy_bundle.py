"""The searchers with memory as bundles (issue 22): exported from a run, loaded with the
MBMARL bundle's hostile-file checks, and flown by ``deploy simulate`` exactly as the compiled
controller's episodes (numpy and onnxruntime, at a lossy link)."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.belief_input import BeliefInputConfig, belief_encoder
from mbmarl.algos.recurrent import controller, init_net
from mbmarl.algos.registry import BELIEF_INPUT, MBMARL, RECURRENT
from mbmarl.core import loop
from mbmarl.core.rollout import run_trials
from mbmarl.deploy import policy_bundle
from mbmarl.deploy.bundle_files import BundleError, bundle_hash, sha256_file
from mbmarl.deploy.policy_bundle import PolicyBundle
from mbmarl.deploy.policy_export import export_policy_bundle
from mbmarl.deploy.simulate_policy import fly_policy
from mbmarl.envs.registry import make_env
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run_config import RunConfig
from mbmarl.support.errors import InputError

AGENTS, STEPS = 3, 40


def _spread(params):
    params = jax.tree_util.tree_map(np.asarray, params)
    params["gru"] = {k: v * 3.0 for k, v in params["gru"].items()}  # moves that vary
    params["pi"]["w"] = params["pi"]["w"] * 30.0
    return params


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("policy") / "run"
    cfg = RunConfig.from_dict({"env": "plume", "agents": AGENTS, "max_steps": STEPS, "seeds": 1,
                               "algorithms": [RECURRENT, BELIEF_INPUT]})
    env = make_env(cfg.env_spec())
    folder = RunFolder(root)
    folder.write_config(cfg, env.spec)
    enc = belief_encoder(env, BeliefInputConfig())
    params = {RECURRENT: _spread(init_net(jax.random.PRNGKey(1), env.obs_dim, env.num_actions,
                                          16, np.asarray(env.obs_scale(), np.float32))),
              BELIEF_INPUT: _spread(init_net(jax.random.PRNGKey(2), enc.dim, env.num_actions,
                                             64, enc.scale))}
    # a belief that moves a little moves the agent: what arrives over the link shows
    params[BELIEF_INPUT]["inp"]["w"] = params[BELIEF_INPUT]["inp"]["w"] * 300.0
    folder.save_params(0, params)
    return root, env, enc, params


@pytest.fixture(scope="module")
def bundles(run_folder, tmp_path_factory):
    root = run_folder[0]
    out = tmp_path_factory.mktemp("policy-bundles")
    for algo in (RECURRENT, BELIEF_INPUT):
        export_policy_bundle(root, out / algo, algo)
    return out


@pytest.mark.parametrize("algo", [RECURRENT, BELIEF_INPUT])
def test_simulated_missions_are_the_compiled_controllers_episodes(run_folder, bundles, algo):
    _, env, enc, params = run_folder
    p = 0.5
    ctl = controller(params[algo], enc if algo == BELIEF_INPUT else None, p)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 3, STEPS)
    pb = PolicyBundle.load(bundles / algo)
    for backend in ("numpy", "onnxruntime"):
        m = fly_policy(pb, env, 3, p, seed=0, backend=backend)
        np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
        np.testing.assert_array_equal(m.success, np.asarray(r.success))
        np.testing.assert_allclose(m.returns, np.asarray(r.returns), rtol=1e-6, atol=1e-3)
    assert len(np.unique(np.asarray(r.returns))) > 1  # the agents did different things


def test_a_recorded_belief_flight_shows_the_belief_and_the_link(run_folder, bundles, tmp_path):
    from PIL import Image

    _, env, enc, params = run_folder
    ctl = controller(params[BELIEF_INPUT], enc, 0.5)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 2, STEPS,
                   True)
    m = fly_policy(PolicyBundle.load(bundles / BELIEF_INPUT), env, 2, 0.5, record=True)
    traj, views = m.replay["trajectory"], m.replay["views"]
    np.testing.assert_allclose(traj, np.asarray(r.trajectory)[0][: len(traj)], atol=1e-5)
    assert views["belief"].shape == (len(traj) - 1, m.replay["cells"].shape[1])
    np.testing.assert_allclose(views["belief"].sum(-1), 1.0, atol=1e-6)
    assert views["received"].shape == (len(traj) - 1, env.num_agents, env.num_agents)
    out = tmp_path / "b.gif"
    assert cli.main(["deploy", "simulate", str(bundles / BELIEF_INPUT), "--missions", "1",
                     "--video", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == len(traj)


def _retamper(bundle, edit_meta=None, edit_weights=None):
    """Edit a bundle and make its hashes consistent again (a forger's bundle)."""
    meta = json.loads((bundle / "bundle.json").read_text())
    if edit_weights:
        with np.load(bundle / "weights.npz") as z:
            arrays = dict(z)
        edit_weights(arrays)
        np.savez(bundle / "weights.npz", **arrays)
        meta["files"]["weights.npz"] = sha256_file(bundle / "weights.npz")
    if edit_meta:
        edit_meta(meta)
    meta["hash"] = bundle_hash(meta)
    (bundle / "bundle.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("how, message", [
    ("edited", "does not match its hash"),
    ("weights", "does not match its hash"),
    ("nan", "NaN or inf"),
    ("shape", "must have shape"),
    ("lattice", "whole numbers"),
    ("outside", "is not a file of this bundle"),
    ("algorithm", "algorithm must be one of"),
    ("list", "missing the policy's arrays"),
    ("array on the path", "malformed array names|missing the policy"),
    ("ragged cells", "missing belief/cells"),
    ("comm loss", "trained_comm_loss must be a number"),
    ("huge belief", "entries"),
])
def test_a_tampered_bundle_is_one_line(bundles, tmp_path, how, message):
    import shutil

    b = tmp_path / "b"
    shutil.copytree(bundles / BELIEF_INPUT, b)
    if how == "edited":
        meta = json.loads((b / "bundle.json").read_text())
        meta["num_agents"] = 2
        (b / "bundle.json").write_text(json.dumps(meta))
    elif how == "weights":
        (b / "weights.npz").write_bytes((b / "weights.npz").read_bytes()[:-10] + b"0" * 10)
    elif how == "nan":
        _retamper(b, edit_weights=lambda a: a["policy/pi/w"].__setitem__((0, 0), np.nan))
    elif how == "shape":
        _retamper(b, edit_weights=lambda a: a.__setitem__("policy/gru/u", a["policy/gru/u"][1:]))
    elif how == "lattice":
        _retamper(b, edit_weights=lambda a: a.__setitem__("belief/lattice",
                                                          a["belief/lattice"] + 0.5))
    elif how == "outside":
        _retamper(b, edit_meta=lambda m: m["files"].__setitem__(
            "../secret.npz", m["files"]["weights.npz"]))
    elif how == "algorithm":
        _retamper(b, edit_meta=lambda m: m.__setitem__("algorithm", MBMARL))
    elif how == "list":
        _retamper(b, edit_weights=lambda a: (a.clear(), a.__setitem__("0", np.zeros(1))))
    elif how == "array on the path":
        _retamper(b, edit_weights=lambda a: a.__setitem__("policy", np.zeros(1)))
    elif how == "ragged cells":
        def ragged(a):
            del a["belief/cells"]
            a["belief/cells/0"], a["belief/cells/1"] = np.zeros(2), np.zeros(3)
        _retamper(b, edit_weights=ragged)
    elif how == "comm loss":
        _retamper(b, edit_meta=lambda m: m.__setitem__("trained_comm_loss", "half"))
    elif how == "huge belief":
        _retamper(b, edit_weights=lambda a: a.__setitem__("belief/log_q", np.zeros(100_000)))
    with pytest.raises(BundleError, match=message):
        PolicyBundle.load(b)
    assert cli.main(["deploy", "simulate", str(b), "--missions", "1"]) == 2


def test_the_bundle_agrees_with_the_registry():
    from mbmarl.algos import belief_input, registry

    assert set(policy_bundle.ALGORITHMS) == {registry.RECURRENT, registry.BELIEF_INPUT}
    assert policy_bundle.BELIEF_EXTRA == belief_input.EXTRA
    assert policy_bundle.MAX_LATTICE == belief_input.MAX_LATTICE


def test_cli_exports_and_simulates_and_refuses(run_folder, tmp_path, capsys):
    root = str(run_folder[0])
    out = tmp_path / "b"
    assert cli.main(["export", "onnx", root, "--out", str(out), "--json"]) == 2  # two to pick
    assert "--algorithm" in capsys.readouterr().err
    assert cli.main(["export", "onnx", root, "--algorithm", MBMARL, "--out", str(out)]) == 2
    assert not out.exists()
    assert cli.main(["export", "onnx", root, "--algorithm", BELIEF_INPUT, "--out", str(out),
                     "--json"]) == 0
    capsys.readouterr()
    assert cli.main(["deploy", "simulate", str(out), "--missions", "2", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["missions"] == 2 and got["algorithm"] == BELIEF_INPUT
    assert cli.main(["deploy", "simulate", str(out), "--epsilon", "0.1"]) == 2
    with pytest.raises(InputError, match="did not train"):
        export_policy_bundle(root, tmp_path / "c", MBMARL)


def test_a_bad_model_and_odd_files_are_one_line(bundles, tmp_path):
    import os
    import shutil

    b = tmp_path / "b"
    shutil.copytree(bundles / RECURRENT, b)
    (b / "policy.onnx").write_bytes(b"not onnx")
    _retamper(b, edit_meta=lambda m: m["files"].__setitem__("policy.onnx",
                                                            sha256_file(b / "policy.onnx")))
    assert cli.main(["deploy", "simulate", str(b), "--missions", "1",
                     "--backend", "onnxruntime"]) == 2
    fifo = tmp_path / "fifo"
    fifo.mkdir()
    os.mkfifo(fifo / "bundle.json")  # would block a reader that does not check
    assert cli.main(["deploy", "simulate", str(fifo), "--missions", "1"]) == 2


def test_a_belief_bundle_flown_elsewhere_rebuilds_its_belief_for_that_box(
        run_folder, bundles, small_field, tmp_path):
    """On a field of another box and step, the simulator's belief is the one the compiled
    evaluation builds there: the same missions."""
    from mbmarl.deploy.simulate_policy import policy_env
    from mbmarl.fields.io import save_field

    _, _, _, params = run_folder
    path = save_field(small_field, tmp_path / "small.npz")
    pb = PolicyBundle.load(bundles / BELIEF_INPUT)
    own = pb.belief["cells"].copy()
    env, flown = policy_env(pb, path)
    assert env.field.extent[0] == 20.0 and flown.belief["cells"].max() <= 20.0
    assert own.max() > 20.0  # the bundle was trained on a larger box
    np.testing.assert_array_equal(pb.belief["cells"], own)  # the loaded bundle is not changed
    ctl = controller(params[BELIEF_INPUT], belief_encoder(env, BeliefInputConfig()), 0.5)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 2, STEPS)
    m = fly_policy(flown, env, 2, 0.5, seed=0)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
