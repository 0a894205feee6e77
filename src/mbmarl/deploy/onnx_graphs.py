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


def selector_model(params: dict, name: str) -> onnx.ModelProto:
    """A behavior selector: Q over behavior ids of the agent's input (own state first)."""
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
