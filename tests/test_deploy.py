"""ONNX export, the numpy robot runtime, deploy simulate and bench deploy.

The run folder here is made by hand (paper-sized networks, hidden 256, untrained but with G's
logits spread so the admission filter bites): export, parity and the runtime do not depend on
training, and a real pipeline run would cost a minute of compiling (test_run.py exports its
trained tiny run through the CLI)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import onnxruntime as ort
import pytest

from mbmarl import cli
from mbmarl.algos.bcq import admitted, bcq_act
from mbmarl.algos.candidates import BEHAVIORS as BEHAVIOR_SET
from mbmarl.algos.selector import SelectorConfig, mbmarl_controller
from mbmarl.core import loop
from mbmarl.core.nets import apply_mlp, init_mlp
from mbmarl.core.rollout import controller_hooks, run_trials
from mbmarl.deploy.bundle import export_bundle
from mbmarl.deploy.runtime import Agent, Bundle, NumpyModels
from mbmarl.deploy.simulate import _step_draws, bundle_env, fly, load_bundle, mission_keys, summary
from mbmarl.envs.registry import make_env
from mbmarl.pipeline.behaviors import BehaviorSet, save_behaviors
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run_config import RunConfig
from mbmarl.support.errors import InputError

AGENTS, BEHAVIORS, INTERVAL = 3, 3, 3


def _net(key, sizes, scale, spread=1.0):
    p = init_mlp(key, sizes, scale)
    p["layers"][-1]["w"] = p["layers"][-1]["w"] * spread
    return p


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy") / "run"
    cfg = RunConfig.from_dict({
        "env": "plume", "agents": AGENTS, "max_steps": 60, "seeds": 1,
        "algorithms": ["mbmarl"], "selector": {"switch_interval": INTERVAL},
    })
    env = make_env(cfg.env_spec())
    folder = RunFolder(root)
    folder.write_config(cfg, env.spec)
    d, a, scale = env.obs_dim, env.num_actions, env.obs_scale()
    keys = jax.random.split(jax.random.PRNGKey(7), 8)
    sizes = [d, 256, a]
    bs = BehaviorSet(
        q=_stack([_net(keys[k], sizes, scale, 30.0) for k in range(BEHAVIORS)]),
        g=_net(keys[4], sizes, scale, 20.0),
        bcq=_net(keys[5], sizes, scale, 30.0),
        info={"tau": 0.3, "behaviors": BEHAVIORS},
    )
    save_behaviors(bs, folder.behaviors(0))
    sel = _stack([_net(k, [AGENTS * d, 256, BEHAVIORS], np.tile(scale, AGENTS), 10.0)
                  for k in jax.random.split(keys[6], AGENTS)])
    folder.save_params(0, {"mbmarl": sel})
    return root, env, bs, sel


@pytest.fixture(scope="module")
def bundle_dir(run_folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("bundles") / "b"
    export_bundle(run_folder[0], out)
    return out


def _states(env, count=10_000, seed=0):
    hi = np.asarray(env.obs_scale(), np.float32)
    rng = np.random.default_rng(seed)
    return (rng.uniform(-0.1, 1.1, (count, env.obs_dim)) * hi).astype(np.float32)


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_onnx_models_match_jax_on_10000_states(run_folder, bundle_dir):
    _, env, bs, sel = run_folder
    obs = _states(env)
    nets = [(f"behavior_{k}.onnx", bs.behavior(k)) for k in range(BEHAVIORS)]
    for name, q in [*nets, ("bcq.onnx", bs.bcq)]:
        action, qv, ok = _session(bundle_dir / name).run(None, {"obs": obs})
        jok = np.asarray(admitted(bs.g, obs, bs.tau))
        assert 0.05 < 1 - jok.mean() < 0.95, "the filter must admit some actions, not all"
        np.testing.assert_array_equal(ok, jok)
        np.testing.assert_array_equal(action, np.asarray(bcq_act(q, bs.g, obs, bs.tau)))
        jq = np.asarray(apply_mlp(q, obs))
        np.testing.assert_allclose(qv[jok], jq[jok], rtol=1e-5, atol=1e-5)
        assert (qv[~jok] == -1e9).all()
    inputs = np.concatenate([_states(env, seed=s) for s in range(AGENTS)], axis=1)
    for i in range(AGENTS):
        values, choice = _session(bundle_dir / f"selector_agent_{i}.onnx").run(
            None, {"inputs": inputs})
        jv = np.asarray(apply_mlp(jax.tree_util.tree_map(lambda x, i=i: x[i], sel), inputs))
        np.testing.assert_allclose(values, jv, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(choice, jv.argmax(-1))
        assert len(np.unique(choice)) > 1


@pytest.mark.parametrize("tau", [0.0, 1.0])
def test_onnx_filter_limits(run_folder, tmp_path, tau):
    """tau = 0 admits every action (Q-learning); tau = 1 only G's argmax (cloning)."""
    from mbmarl.deploy.onnx_graphs import bcq_model

    _, env, bs, _ = run_folder
    path = tmp_path / "m.onnx"
    path.write_bytes(bcq_model(bs.bcq, bs.g, tau, "m").SerializeToString())
    obs = _states(env, 2000)
    action, _, ok = _session(path).run(None, {"obs": obs})
    q, g = np.asarray(apply_mlp(bs.bcq, obs)), np.asarray(apply_mlp(bs.g, obs))
    expected = q.argmax(-1) if tau == 0 else g.argmax(-1)
    np.testing.assert_array_equal(action, expected)
    assert ok.sum(-1).min() == (env.num_actions if tau == 0 else 1)


def test_numpy_runtime_matches_onnx_and_runs_without_jax(bundle_dir, run_folder):
    _, env, *_ = run_folder
    bundle = Bundle.load(bundle_dir)
    obs = _states(env, 2000)
    for k in range(BEHAVIORS):
        onnx_action = _session(bundle_dir / f"behavior_{k}.onnx").run(["action"], {"obs": obs})
        np.testing.assert_array_equal(NumpyModels(bundle).behavior(k, obs), onnx_action[0])
    script = f"""
import json, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("jax", "jaxlib", "onnxruntime", "onnx"):
            raise ImportError("blocked: " + name)
sys.meta_path.insert(0, Block())
import numpy as np
from mbmarl.deploy.runtime import Agent, Bundle
b = Bundle.load({str(bundle_dir)!r})
rng = np.random.default_rng(1)
states = rng.uniform(0, 1, (40, b.num_agents, b.obs_dim)) * np.array(b.meta["obs_scale"])
agent = Agent(b, 1)
acts = [int(agent.start(states[0]))]
for t in range(1, 40):
    for j in range(b.num_agents):
        if (t + j) % 3:  # a lossy link: some messages never come
            agent.receive(j, states[t, j])
    acts.append(int(agent.decide(states[t, 1])))
print(json.dumps({{"acts": acts, "mods": sorted(m for m in sys.modules
                   if m.split(".")[0] in ("jax", "jaxlib", "onnx", "onnxruntime", "gymnasium")),
                   "ours": sorted(m for m in sys.modules if m.split(".")[0] == "mbmarl")}}))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    got = json.loads(out.stdout)
    assert got["mods"] == []
    # the runtime stands on the ground floor: nothing of the package but the bundle reader,
    # the error type, the algorithms' names and the npz reader, which import the standard
    # library and numpy only; and what `import mbmarl` runs, the Gymnasium ids' import hook
    # (standard library alone: it imports gymnasium only once the user has)
    assert got["ours"] == ["mbmarl", "mbmarl.adapters", "mbmarl.adapters.ids", "mbmarl.deploy",
                           "mbmarl.deploy.bundle_files", "mbmarl.deploy.runtime",
                           "mbmarl.support", "mbmarl.support.errors", "mbmarl.support.names",
                           "mbmarl.support.npz"]
    from mbmarl.algos.registry import BCQ
    from mbmarl.deploy import runtime

    assert runtime.BCQ == BCQ  # the bundle names the plain policy by the algorithm's name
    # The same loop in this process, through onnxruntime's models: the same actions.
    from mbmarl.deploy.simulate import OrtModels

    rng = np.random.default_rng(1)
    states = rng.uniform(0, 1, (40, AGENTS, env.obs_dim)) * np.array(bundle.meta["obs_scale"])
    agent = Agent(bundle, 1, OrtModels(bundle))
    acts = [int(agent.start(states[0]))]
    for t in range(1, 40):
        for j in range(AGENTS):
            if (t + j) % 3:
                agent.receive(j, states[t, j])
        acts.append(int(agent.decide(states[t, 1])))
    assert acts == got["acts"]
    assert len(set(acts)) > 1


@pytest.mark.parametrize("p", [0.0, 0.5, 1.0])
def test_simulated_missions_are_the_jax_controllers_episodes(bundle_dir, run_folder, p):
    """The runtime flies exactly the compiled controller's episodes (same starts, same link
    draws, same moves, same returns), with numpy and with onnxruntime, at any message loss."""
    _, env, bs, sel = run_folder
    bundle = load_bundle(bundle_dir)
    ctl = mbmarl_controller(sel, bs.arrays(), SelectorConfig(switch_interval=INTERVAL), p)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 6,
                   env.max_steps)
    for backend in ("numpy", "onnxruntime"):
        m = fly(bundle, env, 6, p, seed=0, backend=backend)
        np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
        np.testing.assert_array_equal(m.success, np.asarray(r.success))
        np.testing.assert_allclose(m.returns, np.asarray(r.returns), rtol=1e-6, atol=1e-3)


def test_the_simulated_link_draws_what_the_compiled_controller_draws(run_folder):
    """Step by step, the messages that arrive in the simulator are the ones that arrive in the
    compiled MBMARL controller's episode (the parity above holds at any p because of this)."""
    _, env, bs, sel = run_folder
    p, steps, missions = 0.5, int(env.max_steps), 4
    ctl = mbmarl_controller(sel, bs.arrays(), SelectorConfig(switch_interval=INTERVAL), p)
    hooks = controller_hooks(ctl)
    seen = hooks._replace(learn=lambda k, c, ep, s: (c, ep, ep[0][0].comm.received))
    keys = mission_keys(0, missions)
    compiled = jax.vmap(
        lambda k: loop.run_episode(env, env.default_params(), seen, None, k, steps)[2])(keys)
    _, links = _step_draws(keys, steps, AGENTS, p)
    links = np.asarray(links)
    np.testing.assert_array_equal(links[:, 1:], np.asarray(compiled)[:, 1:])
    lost = ~links[:, 1:][..., ~np.eye(AGENTS, dtype=bool)]
    assert 0.4 < lost.mean() < 0.6
    assert links[..., np.eye(AGENTS, dtype=bool)].all()  # an agent always has its own state


def test_a_recorded_flight_is_the_compiled_replay(bundle_dir, run_folder):
    """``record``: the first mission as the compiled controller's replay shows it, step by
    step (the observations, each agent's behavior, the messages that arrived)."""
    from mbmarl.core.rollout import VIEWS

    _, env, bs, sel = run_folder
    p = 0.5
    ctl = mbmarl_controller(sel, bs.arrays(), SelectorConfig(switch_interval=INTERVAL), p)
    r = jax.device_get(run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"),
                                  2, env.max_steps, VIEWS))
    m = fly(load_bundle(bundle_dir), env, 2, p, seed=0, record=True)
    t = m.replay["trajectory"].shape[0] - 1  # the flight stops when every agent is done
    np.testing.assert_allclose(m.replay["trajectory"], r.trajectory[0][: t + 1], atol=1e-5)
    for k in ("behavior", "received"):
        np.testing.assert_array_equal(m.replay["views"][k], r.metrics["views"][k][0][:t])
    assert not m.replay["views"]["received"].all()  # p 0.5: some messages were lost


def test_cli_simulate_video(bundle_dir, tmp_path, capsys, small_field):
    from hostile import refused
    from PIL import Image

    from mbmarl.fields.io import save_field

    refused(["deploy", "simulate", str(bundle_dir), "--missions", "2", "--video",
             str(tmp_path / "v.avi")], tmp_path, capsys, "a video must end in")
    other = save_field(small_field, tmp_path / "other.npz")  # not the bundle's world
    refused(["deploy", "simulate", str(bundle_dir), "--missions", "2", "--field", str(other),
             "--video", str(tmp_path / "v.gif")], tmp_path, capsys, "not the field this bundle")
    out = tmp_path / "v.gif"
    assert cli.main(["deploy", "simulate", str(bundle_dir), "--missions", "2",
                     "--video", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames >= 2


def test_lost_messages_keep_the_last_state(bundle_dir):
    bundle = Bundle.load(bundle_dir)
    agent = Agent(bundle, 0)
    start = np.arange(AGENTS * 4, dtype=np.float32).reshape(AGENTS, 4)
    agent.start(start)
    agent.receive(1, start[1] + 100, arrived=False)
    agent.receive(2, start[2] + 5)
    agent.decide(start[0] + 1)
    np.testing.assert_array_equal(agent.last[1], start[1])
    np.testing.assert_array_equal(agent.last[2], start[2] + 5)
    np.testing.assert_array_equal(agent.last[0], start[0] + 1)
    # The selector's input is own state first, then the others in cyclic order.
    other = Agent(bundle, 2)
    other.start(start)
    assert list(other.order) == [2, 0, 1]


def test_cli_simulate_and_bench_deploy(bundle_dir, capsys):
    rc = cli.main(["deploy", "simulate", str(bundle_dir), "--missions", "5", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["missions"] == out["trials"] == 5 and 0 <= out["agent_success_rate"] <= 1
    assert out["comm_loss"] == 0.5 and out["switch_interval"] == INTERVAL
    rc = cli.main(["bench", "deploy", str(bundle_dir), "--missions", "4", "--timing-missions",
                   "1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["runtimes_agree"] and out["switch_interval"] == 2 and out["comm_loss"] == 0.8
    rows = {r["runtime"]: r for r in out["results"]}
    assert set(rows) == {"numpy", "onnxruntime", "jax", "jax-compiled-batch"}
    for name in ("numpy", "onnxruntime", "jax"):
        assert rows[name]["decision_us"] > 0 and rows[name]["mission_s"] > 0
    assert rows["numpy"]["successes"] == rows["onnxruntime"]["successes"]


def _broken(bundle_dir, tmp_path, how):
    b = tmp_path / "broken"
    shutil.copytree(bundle_dir, b)
    if how == "missing model":
        (b / "selector_agent_1.onnx").unlink()
    elif how == "tampered model":
        with open(b / "behavior_0.onnx", "ab") as fh:
            fh.write(b"\0")
    elif how == "edited settings":
        meta = json.loads((b / "bundle.json").read_text())
        meta["tau"] = 0.9
        (b / "bundle.json").write_text(json.dumps(meta))
    elif how == "not json":
        (b / "bundle.json").write_text("{")
    return b


@pytest.mark.parametrize("how, message", [
    ("missing model", "selector_agent_1.onnx is missing"),
    ("tampered model", "behavior_0.onnx does not match its hash"),
    ("edited settings", "bundle.json does not match its hash"),
    ("not json", "unreadable"),
])
def test_bad_bundles_are_one_line_errors(bundle_dir, tmp_path, capsys, how, message):
    b = _broken(bundle_dir, tmp_path, how)
    assert cli.main(["deploy", "simulate", str(b), "--missions", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_export_refuses_runs_without_trained_parameters(run_folder, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(run_folder[0], run)
    (run / "seed_0" / "params.npz").unlink()
    assert cli.main(["export", "onnx", str(run), "--out", str(tmp_path / "b")]) == 2
    assert "params.npz is missing" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_a_field_the_bundle_was_not_trained_for_is_refused(bundle_dir, utm_cloud_csv):
    bundle = load_bundle(bundle_dir)
    with pytest.raises(InputError, match="not the field this bundle was trained for"):
        bundle_env(bundle, utm_cloud_csv[0])
    assert summary(fly(bundle, bundle_env(bundle), 2, 0.5)).keys() >= {"success_rate"}


def test_the_runtime_checks_its_inputs_and_returns_ints(bundle_dir):
    """A NaN reading, a wrong shape or an unknown sender is one BundleError line; one mission's
    actions are Python ints (issue 24)."""
    from mbmarl.deploy.runtime import Agent, Bundle, BundleError

    bundle = Bundle.load(bundle_dir)
    n, d = bundle.num_agents, bundle.obs_dim
    agent = Agent(bundle, 0)
    first = agent.start(np.zeros((n, d)))
    assert type(first) is int
    assert type(agent.decide(np.ones(d))) is int
    with pytest.raises(BundleError, match="NaN or inf"):
        agent.decide(np.full(d, np.nan))
    with pytest.raises(BundleError, match="must have shape"):
        agent.decide(np.ones(d + 1))
    with pytest.raises(BundleError, match="sender must be an agent index"):
        agent.receive(n + 3, np.ones(d))
    with pytest.raises(BundleError, match="NaN or inf"):
        agent.start(np.full((n, d), np.inf))
    batch = Agent(bundle, 0)
    acts = batch.start(np.zeros((5, n, d)))
    assert acts.shape == (5,) and acts.dtype == np.int64


def _python_blocks(path):
    import re

    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def test_every_python_block_of_the_readme_and_docs_runs(bundle_dir, tmp_path, monkeypatch):
    """The README's and docs' Python snippets run as written (issue 24), from a folder holding
    the bundle they name (a small one: the snippets read its sizes)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    blocks = [b for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))]
              for b in _python_blocks(p)]
    assert len(blocks) >= 3
    (tmp_path / "six-bundle").symlink_to(bundle_dir, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, "<README block>", "exec"), {"__name__": "readme"})


def test_a_model_runs_from_its_documented_metadata_alone(bundle_dir):
    """Plain onnxruntime, names from the model's metadata_props only (issue 24)."""
    import onnxruntime as ort

    from mbmarl import __version__

    sess = ort.InferenceSession(str(bundle_dir / "behavior_0.onnx"),
                                providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta()
    props = meta.custom_metadata_map
    assert meta.producer_name == "mbmarl" and meta.version is not None
    assert float(props["masking_value"]) == -1e9 and 0 <= float(props["tau"]) <= 1
    scale = [float(x) for x in props["obs_scale"].split(",")]
    (name,) = props["inputs"].split(",")
    outs = props["outputs"].split(",")
    got = dict(zip(outs, sess.run(outs, {name: np.zeros((2, len(scale)), np.float32)}),
                   strict=True))
    assert got["action"].shape == (2,)
    import json

    interval = json.loads((bundle_dir / "bundle.json").read_text())["switch_interval"]
    for i in (0, 1):  # each selector says whose it is and how often it picks (issue 38)
        sel = ort.InferenceSession(str(bundle_dir / f"selector_agent_{i}.onnx"),
                                   providers=["CPUExecutionProvider"])
        props = sel.get_modelmeta().custom_metadata_map
        assert "own state first" in props["input_order"]
        assert int(props["agent_index"]) == i and int(props["switch_interval"]) == interval
    import onnx

    assert onnx.load(str(bundle_dir / "bcq.onnx")).producer_version == __version__


def test_the_runtime_reads_parameter_trees_by_the_library_rule():
    """The runtime keeps its own copy of treeio's list rule (it imports numpy only)."""
    from mbmarl.artifacts import treeio
    from mbmarl.deploy import bundle_files

    nested = {"q": {"layers": {"1": {"w": 3}, "0": {"w": 1, "b": 2}}, "10": {"x": 4}}}
    want = {"q": {"layers": [{"w": 1, "b": 2}, {"w": 3}], "10": {"x": 4}}}
    assert treeio.listify(nested) == bundle_files.listify(nested) == want
    for rule in (treeio.listify, bundle_files.listify):  # a list with a hole is no list
        with pytest.raises(KeyError):
            rule({"0": 4, "2": 5})


def test_the_robot_loop_example_flies_a_bundle(bundle_dir, capsys):
    """examples/robot_loop.py as a user runs it, on the test bundle."""
    import runpy
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "robot_loop.py"
    argv = sys.argv
    sys.argv = [str(script), str(bundle_dir), "--steps", "5"]
    try:
        with pytest.raises(SystemExit) as done:
            runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "step 0: highest reading" in out and "step 4:" in out


def test_evaluate_video_replays_mbmarl_with_each_agents_behavior(run_folder, tmp_path, capsys,
                                                                 monkeypatch):
    from hostile import refused
    from PIL import Image

    from mbmarl.reporting import replay

    root = run_folder[0]
    refused(["evaluate", str(root), "--trials", "2", "--video", str(tmp_path / "v.gif"),
             "--show", "nope"], tmp_path, capsys, "no 'nope' to replay")
    refused(["evaluate", str(root), "--trials", "2", "--plot", str(tmp_path / "v.txt")],
            tmp_path, capsys, "figure must be .png")
    shown = {}
    real = replay.replay_frames
    monkeypatch.setattr(replay, "replay_frames",
                        lambda *a, **kw: shown.update(views=a[4]) or real(*a, **kw))
    out, still = tmp_path / "v.gif", tmp_path / "paths.png"
    assert cli.main(["evaluate", str(root), "--trials", "2", "--video", str(out),
                     "--plot", str(still)]) == 0
    assert still.stat().st_size > 0  # every trial of the first seed over the field
    behaviors = np.asarray(shown["views"]["behavior"])  # [steps, agents]: each one's behavior
    assert behaviors.shape == (60, AGENTS) and behaviors.dtype.kind in "iu"
    assert behaviors.min() >= 0 and behaviors.max() < BEHAVIORS
    link = np.asarray(shown["views"]["received"])  # [steps, receiver, sender]: the link
    assert link.shape == (60, AGENTS, AGENTS) and link.dtype == bool
    assert link[:, np.arange(AGENTS), np.arange(AGENTS)].all()  # one's own state always
    with Image.open(out) as gif:
        assert gif.n_frames >= 2


def test_every_algorithm_says_which_bundle_it_exports_to_or_why_it_cannot():
    from mbmarl.algos import registry
    from mbmarl.deploy import policy_bundle

    ready = {a.name: a.bundle for a in registry.algorithms() if a.bundle}
    assert ready == {registry.MBMARL: "mbmarl", registry.RECURRENT: "policy",
                     registry.BELIEF_INPUT: "policy", registry.INFOTAXIS: "planner",
                     registry.GRADIENT: "planner", registry.MAAC: "actor",
                     registry.REINFORCE: "actor", registry.BCQ: "actor",
                     registry.TRACKING_INFOTAXIS: "planner", registry.BELIEF_VALUE: "planner"}
    assert {n for n, b in ready.items() if b == "policy"} == set(policy_bundle.ALGORITHMS)
    assert {n for n, b in ready.items() if b == "planner"} == set(policy_bundle.PLANNERS)
    assert {n for n, b in ready.items() if b == "actor"} == set(policy_bundle.ACTORS)
    for a in registry.algorithms():
        assert a.bundle or len(a.no_bundle) > 10, a.name  # a reason a user can read
    with pytest.raises(ValueError, match="bundle must be one of"):
        registry.Algorithm(name="x", summary="", controller=None, bundle="zip")


def _retrained(run_folder, tmp_path, **edits):
    """A copy of the run folder whose config says something else (nothing retrained)."""
    root = tmp_path / "edited"
    shutil.copytree(run_folder[0], root)
    folder = RunFolder(root)
    cfg, spec = folder.read_config()
    folder.write_config(RunConfig.from_dict({**cfg.to_dict(), **edits}), spec)
    return root


def test_export_names_why_an_algorithm_has_no_bundle(run_folder, tmp_path, capsys):
    from hostile import refused

    from mbmarl.algos.registry import BCQ, MAAC, MBMARL, RANDOM_SWITCH
    from mbmarl.support.names import RANDOM

    root = _retrained(run_folder, tmp_path, algorithms=[MBMARL, BCQ, RANDOM_SWITCH])
    out = str(tmp_path / "b")
    refused(["export", "onnx", str(root), "--algorithm", RANDOM_SWITCH, "--out", out],
            tmp_path, capsys, "random-switch cannot be exported: an ablation of MBMARL")
    refused(["export", "onnx", str(root), "--algorithm", MAAC, "--out", out], tmp_path,
            capsys, f"did not train '{MAAC}'", f"exportable: {MBMARL}, {BCQ}")
    two = {"switch_interval": INTERVAL, "behaviors": [BEHAVIOR_SET, RANDOM]}
    picked = _retrained(run_folder, tmp_path / "p", selector=two)
    refused(["export", "onnx", str(picked), "--out", out], tmp_path, capsys,
            "pick among behaviors, random", "the BCQ behaviors only")


def test_plain_bcq_exports_and_flies_the_compiled_controllers_missions(run_folder, tmp_path,
                                                                       capsys):
    """The behavior set's plain BCQ, one policy for every agent, as a policy bundle: numpy
    agents fly the compiled greedy controller's missions."""
    from mbmarl.algos.bcq import greedy_controller
    from mbmarl.algos.registry import BCQ, MBMARL
    from mbmarl.deploy.policy_bundle import PolicyBundle
    from mbmarl.deploy.simulate_policy import fly_policy

    _, env, bs, _ = run_folder
    root = _retrained(run_folder, tmp_path, algorithms=[MBMARL, BCQ])
    assert cli.main(["export", "onnx", str(root), "--algorithm", BCQ, "--out",
                     str(tmp_path / "b"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["algorithm"] == BCQ
    pb = PolicyBundle.load(tmp_path / "b")
    assert pb.meta["tau"] == 0.3 and pb.meta["actor_out"] == BCQ  # its rule: Eq. 1
    r = run_trials(env, env.default_params(), greedy_controller(bs.bcq, bs.g, 0.3),
                   loop.phase_key(0, "evaluate"), 3, 60)
    m = fly_policy(pb, env, 3, 0.5, seed=0)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
    assert len(np.unique(np.asarray(r.returns))) > 1
