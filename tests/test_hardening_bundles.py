"""Issue 39, group C: an MBMARL bundle's models are bounded and its decisions checked.

A tampered bundle (its ``files`` re-hashed, as an attacker would) whose ONNX model loops, runs
too long, returns actions out of range or of the wrong size, or whose weights overflow to NaN,
is one line and exit 2, in every backend; so are numbers in ``bundle.json`` or ``weights.npz``
that no exporter writes. The bundle is test_hostile_bundle's tiny one (grid, hidden 8): every
case but one is refused before a mission is flown."""

from __future__ import annotations

import json
import re
import time

import numpy as np
import onnx
import pytest
import test_hostile_bundle
from hostile import refused
from onnx import TensorProto, helper, numpy_helper
from test_hostile_bundle import _edit, _sha

from mbmarl.deploy import onnx_graphs
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.runtime import Agent, Bundle

made, work = test_hostile_bundle.made, test_hostile_bundle.work  # its fixtures: one bundle
SIM = ["deploy", "simulate", "b", "--missions", "2"]
SIM_ORT = [*SIM, "--backend", "onnxruntime"]


def _put_model(bundle, name: str, model: onnx.ModelProto) -> None:
    (bundle / name).write_bytes(model.SerializeToString())
    _edit(bundle, lambda m: m["files"].update({name: _sha(bundle / name)}))


def _put_weights(bundle, edit) -> None:
    with np.load(bundle / "weights.npz") as z:
        arrays = dict(z)
    edit(arrays)
    np.savez(bundle / "weights.npz", **arrays)
    _edit(bundle, lambda m: m["files"].update({"weights.npz": _sha(bundle / "weights.npz")}))


def _rewire_action(model: onnx.ModelProto, nodes) -> onnx.ModelProto:
    """``model`` whose ``action`` output is ``nodes(argmax output)`` (a list of nodes, the last
    one's output the new action)."""
    g = model.graph
    out = next(n for n in g.node if list(n.output) == ["action"])
    new = nodes(out.input[0])
    g.node.remove(out)
    g.node.extend([*new, helper.make_node("Identity", [new[-1].output[0]], ["action"])])
    return model


def _int(g, name, value):
    g.initializer.append(numpy_helper.from_array(np.asarray(value, np.int64), name))
    return name


# ---- case 3: a model that never ends ----------------------------------------------------------


def _loop_model() -> onnx.ModelProto:
    """obs -> action through a ``Loop`` of 2^62 iterations (what the hostile pass shipped)."""
    body = helper.make_graph(
        [helper.make_node("Identity", ["cond"], ["cond_out"]),
         helper.make_node("Identity", ["x"], ["x_out"])], "body",
        [helper.make_tensor_value_info("i", TensorProto.INT64, []),
         helper.make_tensor_value_info("cond", TensorProto.BOOL, []),
         helper.make_tensor_value_info("x", TensorProto.FLOAT, None)],
        [helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("x_out", TensorProto.FLOAT, None)])
    g = helper.make_graph(
        [helper.make_node("Loop", ["trips", "", "obs"], ["looped"], body=body),
         helper.make_node("ArgMax", ["looped"], ["action"], axis=-1, keepdims=0)],
        "loop", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 3])],
        [helper.make_tensor_value_info("action", TensorProto.INT64, ["N"])],
        [numpy_helper.from_array(np.asarray(2**62, np.int64), "trips")])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m


def _custom_domain(m):
    m.graph.node[0].domain = "com.evil"
    m.opset_import.append(helper.make_opsetid("com.evil", 1))
    return m


def _newer_opset(m):
    m.opset_import[0].version = 99
    return m


@pytest.mark.parametrize("tamper, needle", [
    (lambda m: _loop_model(), "'Loop'"),
    (_custom_domain, "com.evil"),
    (_newer_opset, "version 99"),
    (lambda m: _rewire_action(m, lambda a: [helper.make_node(
        "If", [a], ["y"], then_branch=helper.make_graph([], "t", [], []),
        else_branch=helper.make_graph([], "e", [], []))]), "'If'"),
], ids=["loop", "custom-domain", "newer-opset", "if"])
def test_a_model_with_operators_no_bundle_uses_is_refused_before_it_runs(
        work, capsys, monkeypatch, tamper, needle):
    import onnxruntime

    def no_session(*a, **kw):
        raise AssertionError("a model onnxruntime should never have seen")

    model = tamper(onnx.load(work / "b" / "behavior_1.onnx"))
    _put_model(work / "b", "behavior_1.onnx", model)
    real = onnxruntime.InferenceSession
    monkeypatch.setattr(onnxruntime, "InferenceSession",
                        lambda data, *a, **kw: (no_session() if data == model.SerializeToString()
                                                else real(data, *a, **kw)))
    refused(SIM_ORT, work, capsys, "behavior_1.onnx", needle)


def test_the_operator_list_is_what_the_exporter_emits(made):
    used = {n.op_type for p in made.glob("*.onnx") for n in onnx.load(p).graph.node}
    params = {"scale": np.ones(2), "inp": {"w": np.ones((5, 4)), "b": np.ones(4)},
              "gru": {"w": np.ones((4, 12)), "u": np.ones((4, 12)), "b": np.ones(12)},
              "pi": {"w": np.ones((4, 3)), "b": np.ones(3)}}
    used |= {n.op_type for n in onnx_graphs.recurrent_model(params).graph.node}
    assert used == onnx_graphs.OPS


def test_a_decision_that_runs_too_long_is_stopped(monkeypatch):
    """Operators we allow, 300 of them in a row: seconds of work, stopped at the deadline
    (onnxruntime's terminate flag, set from the watching thread)."""
    w = numpy_helper.from_array(np.eye(1024, dtype=np.float32), "w")
    nodes = [helper.make_node("MatMul", [f"m{i - 1}" if i else "obs", "w"], [f"m{i}"])
             for i in range(300)]
    g = helper.make_graph(
        [*nodes, helper.make_node("Identity", ["m299"], ["out"])], "slow",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 1024])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["N", 1024])], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    sess = onnx_graphs.Session(m.SerializeToString(), "slow.onnx")
    assert sess.run(["out"], {"obs": np.ones((1, 1024), np.float32)})[0].shape == (1, 1024)
    monkeypatch.setattr(onnx_graphs, "DECISION_SECONDS", 0.2)
    t0 = time.monotonic()
    with pytest.raises(BundleError, match="slow.onnx: one decision ran past 0.2 s"):
        sess.run(["out"], {"obs": np.ones((256, 1024), np.float32)})  # ~10 s unstopped
    assert time.monotonic() - t0 < 5


def test_a_bundle_of_many_steps_counts_its_step_draws(work, capsys, monkeypatch):
    """3e7 steps of 2 agents: 1.7 GB was the estimate, 12 GB what the step draws hold."""
    import mbmarl.deploy.bench  # noqa: F401  (imported first: it binds the real bundle_env)
    import mbmarl.deploy.simulate as simulate
    from mbmarl.settings import limits

    def no_work(*args, **kw):
        raise AssertionError("missions flown before the size was checked")

    monkeypatch.setattr(limits, "machine_memory", lambda: 16 << 30)
    monkeypatch.setattr(simulate, "bundle_env", no_work)
    _edit(work / "b", lambda m: m["env_spec"].update(max_steps=30_000_000))
    for argv in (SIM, ["bench", "deploy", "b", "--missions", "2"]):
        refused(argv, work, capsys, "2 missions of 2 agents over 30,000,000 steps",
                "GiB of memory")


# ---- case 10: actions out of range, of the wrong size ----------------------------------------


@pytest.mark.parametrize("value", [99, -5])
def test_an_onnx_action_out_of_range_is_refused(work, capsys, value):
    model = _rewire_action(onnx.load(work / "b" / "behavior_0.onnx"), lambda a: [
        helper.make_node("Mul", [a, "zero"], ["zeros"]),
        helper.make_node("Add", ["zeros", "bad"], ["acts"])])
    _int(model.graph, "zero", 0), _int(model.graph, "bad", value)
    _put_model(work / "b", "behavior_0.onnx", model)
    _put_model(work / "b", "behavior_1.onnx", model)
    refused(SIM_ORT, work, capsys, "behavior_", f"action {value} outside 0..")


def test_an_onnx_action_of_the_wrong_size_is_refused(work, capsys):
    model = _rewire_action(onnx.load(work / "b" / "behavior_0.onnx"), lambda a: [
        helper.make_node("Concat", [a, a], ["twice"], axis=0)])
    _put_model(work / "b", "behavior_0.onnx", model)
    _put_model(work / "b", "behavior_1.onnx", model)
    refused(SIM_ORT, work, capsys, "behavior_", "action of shape")


class _Returns:
    """A backend (any: numpy, onnxruntime, the compiled one) whose behaviors return ``acts``."""

    def __init__(self, acts, values=None):
        self.acts, self.values = acts, values

    def behavior(self, k, obs):
        return np.full(obs.shape[:-1], self.acts)

    def selector_values(self, agent, inputs):
        return np.zeros((*inputs.shape[:-1], 2)) if self.values is None else self.values


@pytest.mark.parametrize("models, needle", [
    (_Returns(99), "behavior 0: action 99 outside 0..3"),
    (_Returns(-5), "action -5 outside"),
    (_Returns(1.5), "action 1.5 outside"),
    (_Returns(0, np.full((1, 2), np.nan)), "selector 0: values of NaN or inf"),
    (_Returns(0, np.zeros((1, 7))), "values of shape (1, 7)"),
], ids=["99", "-5", "fraction", "nan-values", "values-shape"])
def test_every_backend_is_checked_by_the_agent(made, models, needle):
    bundle = Bundle.load(made)
    agent = Agent(bundle, 0, models)
    with pytest.raises(BundleError, match=re.escape(needle)):
        agent.start(np.ones((1, bundle.num_agents, bundle.obs_dim)))


# ---- weights that overflow, numbers no exporter writes ----------------------------------------


def _huge(a):
    a["behaviors/layers/0/w"][:] = 3e38


def _tiny_scale(a):
    a["behaviors/scale"][:] = 1e-45


@pytest.mark.parametrize("edit", [_huge, _tiny_scale], ids=["3e38", "1e-45"])
def test_weights_that_overflow_give_no_nan_decision(work, edit):
    _put_weights(work / "b", edit)
    bundle = Bundle.load(work / "b")
    agent = Agent(bundle, 0)
    with pytest.raises(BundleError, match="weights.npz: behavior [01]: Q values of NaN or inf"):
        agent.start(np.ones((bundle.num_agents, bundle.obs_dim)))  # every behavior overflows


def test_overflowing_weights_are_one_line_in_the_cli(work, capsys):
    _put_weights(work / "b", _huge)
    refused(SIM, work, capsys, "Q values of NaN or inf")


def test_an_onnx_model_whose_q_overflows_is_refused(work, capsys):
    bundle = Bundle.load(work / "b")
    q = {**bundle.behaviors[0], "layers": [{**bundle.behaviors[0]["layers"][0],
                                           "w": np.full_like(bundle.behaviors[0]["layers"][0]["w"],
                                                             3e38)},
                                          *bundle.behaviors[0]["layers"][1:]]}
    model = onnx_graphs.bcq_model(q, bundle.g, bundle.tau, "behavior_0")
    for name in ("behavior_0.onnx", "behavior_1.onnx"):
        _put_model(work / "b", name, model)
    refused(SIM_ORT, work, capsys, "behavior_", "Q values of NaN or inf")


def _digits(b):
    text = (b / "bundle.json").read_text()
    (b / "bundle.json").write_text(text.replace('"format"', f'"x": {"9" * 5000}, "format"', 1))


@pytest.mark.parametrize("tamper, needle", [
    (lambda b: _edit(b, lambda m: m.update(obs_scale=[float("nan")] * m["obs_dim"])),
     "obs_scale must list obs_dim positive finite numbers"),
    (lambda b: _edit(b, lambda m: m.update(obs_scale=[-1.0] * m["obs_dim"])), "obs_scale"),
    (lambda b: _put_weights(b, lambda a: a.update({"g/layers/0/w": a["g/layers/0/w"] + 1j})),
     "'g/layers/0/w' holds complex64 values, not real floats"),
    (lambda b: _put_weights(b, lambda a: a.update({"g/scale": a["g/scale"].astype(np.int64)})),
     "'g/scale' holds int64 values"),
    (lambda b: _put_weights(b, lambda a: a.update({"g/layers/0/b": np.full(8, 1e300)})),
     "'g/layers/0/b' holds NaN or inf (or numbers beyond float32)"),
    (_digits, "5,000 digits, more than 100"),
], ids=["nan-obs-scale", "negative-obs-scale", "complex", "integer", "beyond-float32",
        "5000-digits"])
def test_numbers_no_exporter_writes_are_one_line(work, capsys, tamper, needle):
    tamper(work / "b")
    refused(SIM, work, capsys, needle)


def test_a_deep_bundle_json_is_one_line(work, capsys):
    meta = json.loads((work / "b" / "bundle.json").read_text())
    text = json.dumps(meta)[:-1] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}"
    (work / "b" / "bundle.json").write_text(text)
    refused(SIM, work, capsys, "bundle.json: refused", "nested")


def test_the_digit_bound_is_the_config_parsers():
    from mbmarl.deploy import bundle_files
    from mbmarl.settings import bounded

    assert bundle_files.MAX_DIGITS == bounded.MAX_DIGITS
