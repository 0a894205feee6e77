"""The small policy graphs as ONNX models, built node by node from the weights.

The networks are two to three matrix products, so building them with the ``onnx`` package
gives an exact, readable graph with no tracing step: the same operations in the same order as
:func:`mbmarl.core.nets.apply_mlp` (divide by the input scale, MatMul + Add, ReLU, ...), and BCQ's
admission filter G (eq. 1) inside the graph, so a behavior model outputs the action itself.

Inputs have a dynamic batch axis ``N``. Outputs:
- behavior / plain BCQ: ``action`` int64 [N], ``q`` float [N, A] (masked: -1e9 where G does
  not admit the action), ``admitted`` bool [N, A];
- selector: ``values`` float [N, B] (Q over behavior ids), ``behavior`` int64 [N] (greedy).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from mbmarl.support.names import RECURRENT

OPSET = 17
NEG = -1e9


class _Graph:
    def __init__(self, name: str):
        self.name, self.nodes, self.inits, self._n = name, [], [], 0

    def const(self, value, dtype=np.float32) -> str:
        self._n += 1
        name = f"c{self._n}"
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, kind: str, *inputs, **attrs) -> str:
        self._n += 1
        out = f"{kind.lower()}{self._n}"
        self.nodes.append(helper.make_node(kind, list(inputs), [out], **attrs))
        return out

    def mlp(self, params: dict, x: str) -> str:
        h = self.op("Div", x, self.const(params["scale"]))
        layers = params["layers"]
        for i, layer in enumerate(layers):
            h = self.op("Add", self.op("MatMul", h, self.const(layer["w"])), self.const(layer["b"]))
            if i < len(layers) - 1:
                h = self.op("Relu", h)
        return h

    def model(self, inputs, outputs: dict, doc: str, props: dict | None = None
              ) -> onnx.ModelProto:
        nodes = list(self.nodes)
        outs = []
        for name, (src, dtype, shape) in outputs.items():
            nodes.append(helper.make_node("Identity", [src], [name]))
            outs.append(helper.make_tensor_value_info(name, dtype, shape))
        graph = helper.make_graph(nodes, self.name, inputs, outs, self.inits)
        m = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name=__name__.split(".")[0],  # the package
            producer_version=_version(),
            doc_string=doc,
        )
        # what a plain onnxruntime user needs, readable without our code (metadata_props)
        meta = {"inputs": ",".join(i.name for i in inputs), "outputs": ",".join(outputs),
                "input_scaling": "inside the graph (divide by the scale): feed raw observations",
                **(props or {})}
        helper.set_model_props(m, {k: str(v) for k, v in meta.items()})
        m.ir_version = 8  # readable by onnxruntime releases back to 1.10
        onnx.checker.check_model(m, full_check=True)
        return m


def _version() -> str:
    from mbmarl import __version__

    return __version__


def _np(tree):
    if isinstance(tree, dict):
        return {k: _np(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_np(v) for v in tree]
    return np.asarray(tree, np.float32)


def bcq_model(q: dict, g: dict, tau: float, name: str) -> onnx.ModelProto:
    """Eq. 1 with G inside: the admitted action with the largest Q (first on ties)."""
    q, g = _np(q), _np(g)
    d = int(q["scale"].shape[0])
    a = int(q["layers"][-1]["b"].shape[0])
    gr = _Graph(name)
    logp = gr.op("LogSoftmax", gr.mlp(g, "obs"), axis=-1)
    rel = gr.op("Sub", logp, gr.op("ReduceMax", logp, axes=[-1], keepdims=1))
    # tau <= 0 admits every action (Q-learning): a threshold no log-ratio can fall below.
    threshold = np.log(max(tau, 1e-30)) if tau > 0 else -np.inf
    ok = gr.op("GreaterOrEqual", rel, gr.const(threshold))
    masked = gr.op("Where", ok, gr.mlp(q, "obs"), gr.const(NEG))
    action = gr.op("ArgMax", masked, axis=-1, keepdims=0, select_last_index=0)
    obs = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", d])
    outputs = {
        "action": (action, TensorProto.INT64, ["N"]),
        "q": (masked, TensorProto.FLOAT, ["N", a]),
        "admitted": (ok, TensorProto.BOOL, ["N", a]),
    }
    props = {"tau": tau, "masking_value": NEG, "obs_scale": ",".join(f"{x:g}" for x in q["scale"]),
             "action": "argmax of q where admitted (G(a|s) / max G >= tau), first on ties"}
    return gr.model([obs], outputs, f"BCQ policy (eq. 1), tau={tau}: obs [N, {d}] -> action",
                    props)


def selector_model(params: dict, name: str, agent: int | None = None,
                   switch_interval: int | None = None) -> onnx.ModelProto:
    """A behavior selector: Q over behavior ids of the agent's input (own state first); the
    agent it belongs to and how often it picks are in its metadata, so the model alone says
    how to fly it."""
    params = _np(params)
    d = int(params["scale"].shape[0])
    nb = int(params["layers"][-1]["b"].shape[0])
    gr = _Graph(name)
    values = gr.mlp(params, "inputs")
    choice = gr.op("ArgMax", values, axis=-1, keepdims=0, select_last_index=0)
    inputs = helper.make_tensor_value_info("inputs", TensorProto.FLOAT, ["N", d])
    outputs = {
        "values": (values, TensorProto.FLOAT, ["N", nb]),
        "behavior": (choice, TensorProto.INT64, ["N"]),
    }
    props = {"input_order": "own state first, then agents i+1, i+2, ... cyclically",
             "input_scale": ",".join(f"{x:g}" for x in params["scale"])}
    if agent is not None:
        props["agent_index"] = agent
    if switch_interval is not None:
        props["switch_interval"] = switch_interval
        props["switching"] = ("the selector picks a behavior every switch_interval "
                              "decisions, counted from the start; that behavior acts between")
    return gr.model([inputs], outputs, f"behavior selector: inputs [N, {d}] -> behavior id",
                    props)


def recurrent_model(params: dict, name: str = RECURRENT) -> onnx.ModelProto:
    """One decision of the GRU policy (:mod:`mbmarl.algos.recurrent`): ``obs`` [N, D],
    ``prev_action`` int64 [N] (A: no action yet) and ``h`` [N, H] -> ``action`` int64 [N],
    ``h_next`` [N, H], ``logits`` [N, A]. The caller carries ``h_next`` and ``action`` to the
    next call; a mission starts from zeros and A."""
    params = _np(params)
    d = int(params["scale"].shape[0])
    a = int(params["pi"]["b"].shape[0])
    hid = int(params["gru"]["u"].shape[0])
    g = params["gru"]
    gr = _Graph(name)
    onehot = gr.op("OneHot", "prev_action", gr.const(a, np.int64), gr.const([0.0, 1.0]),
                   axis=-1)
    x = gr.op("Concat", gr.op("Div", "obs", gr.const(params["scale"])), onehot, axis=-1)
    x = gr.op("Relu", gr.op("Add", gr.op("MatMul", x, gr.const(params["inp"]["w"])),
                            gr.const(params["inp"]["b"])))
    part = lambda m, k: m[..., k * hid:(k + 1) * hid]
    xs = [gr.op("Add", gr.op("MatMul", x, gr.const(part(g["w"], k))), gr.const(part(g["b"], k)))
          for k in range(3)]
    hs = [gr.op("MatMul", "h", gr.const(part(g["u"], k))) for k in range(3)]
    z = gr.op("Sigmoid", gr.op("Add", xs[0], hs[0]))
    r = gr.op("Sigmoid", gr.op("Add", xs[1], hs[1]))
    cand = gr.op("Tanh", gr.op("Add", xs[2], gr.op("Mul", r, hs[2])))
    h_next = gr.op("Add", gr.op("Mul", gr.op("Sub", gr.const(1.0), z), "h"),
                   gr.op("Mul", z, cand))
    logits = gr.op("Add", gr.op("MatMul", h_next, gr.const(params["pi"]["w"])),
                   gr.const(params["pi"]["b"]))
    action = gr.op("ArgMax", logits, axis=-1, keepdims=0, select_last_index=0)
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", d]),
              helper.make_tensor_value_info("prev_action", TensorProto.INT64, ["N"]),
              helper.make_tensor_value_info("h", TensorProto.FLOAT, ["N", hid])]
    outputs = {"action": (action, TensorProto.INT64, ["N"]),
               "h_next": (h_next, TensorProto.FLOAT, ["N", hid]),
               "logits": (logits, TensorProto.FLOAT, ["N", a])}
    props = {"memory": f"carry h_next and action to the next call; start from h = 0 and "
                       f"prev_action = {a}",
             "obs_scale": ",".join(f"{v:g}" for v in params["scale"])}
    return gr.model(inputs, outputs, f"GRU policy: obs [N, {d}], prev_action, h [N, {hid}] -> "
                    "action, h_next", props)


# ---- a bundle's copy of these graphs, as onnxruntime runs it ---------------------------------

# every operator the builders above emit (a test holds the two together): nothing that loops,
# branches or sizes a tensor from data, so a model's run time is bounded by its inputs
OPS = frozenset({"Add", "ArgMax", "Concat", "Div", "GreaterOrEqual", "Identity", "LogSoftmax",
                 "MatMul", "Mul", "OneHot", "ReduceMax", "Relu", "Sigmoid", "Sub", "Tanh",
                 "Where"})
MAX_DEPTH = 1 << 16  # OneHot's depth: the number of actions (a bundle's at most 2^16)
DECISION_SECONDS = 10.0  # one batched call; ours take milliseconds


def check_model(data: bytes, where: str) -> onnx.ModelProto:
    """A bundle's model, refused (:class:`BundleError`) unless it is a graph like ours: the
    standard operator set up to our opset, only the operators in :data:`OPS` (so no ``Loop``,
    ``Scan`` or ``If``, no subgraph, no local function), its weights inside."""
    from onnx.external_data_helper import _get_all_tensors, uses_external_data

    from mbmarl.deploy.bundle_files import BundleError

    try:
        model = onnx.load_model_from_string(data)
        external = any(uses_external_data(t) for t in _get_all_tensors(model))
    except Exception as exc:  # protobuf's decode errors come in several types
        raise BundleError(f"{where}: not an ONNX model ({exc.__class__.__name__})") from None
    if external:
        raise BundleError(f"{where}: refers to external data files (a bundle's models hold "
                          "their weights inside)")
    for imp in model.opset_import:
        if imp.domain not in ("", "ai.onnx") or not 1 <= imp.version <= OPSET:
            raise BundleError(f"{where}: imports operator set {imp.domain or 'ai.onnx'!r} "
                              f"version {imp.version} (bundles use ai.onnx up to {OPSET})")
    if len(model.functions) or len(model.training_info):
        raise BundleError(f"{where}: defines functions or training graphs (not a bundle's)")
    for node in model.graph.node:
        graphs = [a.name for a in node.attribute if a.type in (onnx.AttributeProto.GRAPH,
                                                                onnx.AttributeProto.GRAPHS)]
        if node.domain not in ("", "ai.onnx") or node.op_type not in OPS or graphs:
            raise BundleError(f"{where}: operator {node.op_type[:40]!r} is not one a bundle's "
                              f"model uses ({', '.join(sorted(OPS))})")
    for t in model.graph.initializer:
        if t.data_type in (TensorProto.INT32, TensorProto.INT64) and (
                np.abs(numpy_helper.to_array(t)) > MAX_DEPTH).any():
            raise BundleError(f"{where}: integer constant {t.name[:40]!r} beyond {MAX_DEPTH}")
    return model


class Session:
    """A checked model (:func:`check_model`) in onnxruntime, from its verified bytes (what runs
    is what was verified), on one thread; every call is stopped once it runs past
    :data:`DECISION_SECONDS` and refused with one line."""

    def __init__(self, data: bytes, where: str):
        import onnxruntime as ort

        from mbmarl.deploy.bundle_files import BundleError

        check_model(data, where)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one small robot core; also fair to the numpy runtime
        try:
            self.sess = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's errors come in several types
            raise BundleError(f"{where}: onnxruntime cannot load it "
                              f"({exc.__class__.__name__})") from None
        self.where, self._options = where, ort.RunOptions

    def run(self, outputs: list, feeds: dict) -> list:
        from mbmarl.deploy.bundle_files import BundleError

        options = self._options()
        limit = DECISION_SECONDS
        t0 = time.monotonic()
        _WATCH.watch(options, t0 + limit)
        try:
            out = self.sess.run(outputs, feeds, options)
        except Exception as exc:  # onnxruntime's errors come in several types
            failed = exc
        else:
            failed = None
        finally:
            _WATCH.done(options)
        if time.monotonic() - t0 > limit:
            raise BundleError(f"{self.where}: one decision ran past {limit:g} s (stopped)")
        if failed is not None:
            raise BundleError(f"{self.where}: onnxruntime failed "
                              f"({failed.__class__.__name__})") from None
        return out


class _Watch:
    """One thread that stops the call in progress at its deadline (onnxruntime checks its
    RunOptions' terminate flag between operators). It sleeps while calls end in time: a call
    costs a lock, not a thread, and wakes it only when due sooner than it would wake."""

    def __init__(self):
        self._cv = threading.Condition()
        self._job = None  # (run options, deadline) of the call in progress
        self._until = None  # when the thread wakes next (None: when told)
        self._thread = None

    def watch(self, options, deadline: float) -> None:
        with self._cv:
            self._job = (options, deadline)
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, daemon=True,
                                                name="mbmarl-onnx-deadline")
                self._thread.start()
            elif self._until is None or deadline < self._until:
                self._cv.notify()

    def done(self, options) -> None:
        with self._cv:
            if self._job is not None and self._job[0] is options:
                self._job = None

    def _loop(self) -> None:
        with self._cv:
            while True:
                job = self._job
                if job is not None and job[1] <= time.monotonic():
                    job[0].terminate = True
                    self._job = job = None
                self._until = None if job is None else job[1]
                self._cv.wait(None if job is None else job[1] - time.monotonic())


_WATCH = _Watch()
