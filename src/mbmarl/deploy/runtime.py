"""The robot side: an exported bundle's decision loop with numpy alone (no JAX, no onnxruntime).

This module imports only the standard library and numpy, so it runs on a small computer next to
the sensors. A bundle (``mbmarl export onnx RUN --out BUNDLE``) holds the behaviors, each
agent's selector and the plain BCQ policy twice: as ONNX models (for onnxruntime or any other
ONNX engine) and as plain weights in ``weights.npz``, which is what this module reads.

One agent's loop, exactly the compiled MBMARL controller's (:func:`mbmarl.algos.selector.
mbmarl_controller`)::

    agent = Agent(Bundle.load("bundle/"), index=i)
    action = agent.start(start_states)       # every agent's start state, known at launch
    while not done:
        ...move by `action`, read the sensor -> own_state...
        for sender, state in messages:       # whatever arrived since the last decision
            agent.receive(sender, state)
        action = agent.decide(own_state)

Message handling: each step every agent broadcasts its state; a message that does not arrive
changes nothing, so the receiver keeps the last state it got from that sender (its launch
state if nothing ever arrived). The agent's own state is always current. The selector's input
is the agent's own state, then the others' last-received states in cyclic order (agent i+1,
i+2, ...). Every ``switch_interval`` decisions (counted from the start) the selector picks a
behavior (greedy, or epsilon-greedy with ``epsilon``); the chosen behavior then acts by eq. 1,
the admitted action (G(a|s) / max G >= tau) with the largest Q.

Every method also takes arrays with leading batch axes (many missions at once, as
``mbmarl deploy simulate`` runs them); a robot passes single states.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbmarl.deploy.bundle_files import (
    MAX_AGENTS,
    BundleError,
    read_listed,
    read_meta_checked,
    read_weights_checked,
    shown,
)
from mbmarl.support.names import BCQ  # the bundle's name of the plain BCQ policy

# numpy, the standard library, bundle_files and the names (numpy and the standard library
# only too): a robot installs nothing else
FORMAT = "mbmarl.bundle"
VERSION = 1
NEG = np.float32(-1e9)  # the masked value of a non-admitted action, as in training


# ---- the networks ----------------------------------------------------------------------------


def mlp(params: dict, x):
    """The library's MLP (:func:`mbmarl.core.nets.apply_mlp`): scale, then ReLU layers, linear
    out."""
    h = np.asarray(x, np.float32) / params["scale"]
    layers = params["layers"]
    for layer in layers[:-1]:
        h = np.maximum(h @ layer["w"] + layer["b"], np.float32(0))
    return h @ layers[-1]["w"] + layers[-1]["b"]


def log_softmax(z):
    m = z.max(-1, keepdims=True)
    s = z - m
    return s - np.log(np.exp(s).sum(-1, keepdims=True))


def admitted(g: dict, obs, tau: float):
    """BCQ's condition C: G(a|s) / max G(.|s) >= tau; tau <= 0 admits every action."""
    logp = log_softmax(mlp(g, obs))
    if tau <= 0:
        return np.ones(logp.shape, bool)
    return logp - logp.max(-1, keepdims=True) >= np.float32(np.log(max(tau, 1e-30)))


def bcq_action(q: dict, g: dict, tau: float, obs):
    """Eq. 1: ``(actions [...], masked Q [..., A])``; ties go to the lowest action."""
    masked = np.where(admitted(g, obs, tau), mlp(q, obs), NEG)
    return masked.argmax(-1).astype(np.int64), masked


def _index(tree, i: int):
    if isinstance(tree, dict):
        return {k: _index(v, i) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_index(v, i) for v in tree]
    return tree[i]


# ---- the bundle ------------------------------------------------------------------------------


def model_names(meta: dict) -> list:
    """Every model file ``models`` names (behaviors, selectors, the plain BCQ policy)."""
    models = meta.get("models")
    if not isinstance(models, dict):
        return [models]
    out = []
    for value in models.values():
        out.extend(value if isinstance(value, list) else [value])
    return out


def _check_models(meta_path: Path, meta: dict, files: dict) -> None:
    """``models`` names the right number of models, each one a verified file of the bundle."""
    models = meta.get("models")
    shape = {"behaviors": meta["num_behaviors"], "selectors": meta["num_agents"], BCQ: None}
    if not isinstance(models, dict) or set(models) != set(shape):
        raise BundleError(f"{meta_path}: models must list {sorted(shape)}")
    for key, count in shape.items():
        value = models[key]
        if count is not None and (not isinstance(value, list) or len(value) != count):
            raise BundleError(f"{meta_path}: models.{key} must list {count} model files")
    for name in model_names(meta):
        if not isinstance(name, str) or name not in files:
            raise BundleError(f"{meta_path}: model {shown(name)} is not in the bundle's "
                              "verified file list")


def _check_numbers(meta_path: Path, meta: dict) -> None:
    def whole(key, lo, hi):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise BundleError(f"{meta_path}: {key} must be a whole number in [{lo}, {hi}], "
                              f"got {shown(v)}")

    whole("num_agents", 1, MAX_AGENTS)
    whole("obs_dim", 1, 1 << 16)
    whole("num_actions", 1, 1 << 16)
    whole("num_behaviors", 1, MAX_AGENTS)
    whole("switch_interval", 1, 2**31 - 1)
    for key in ("tau", "trained_comm_loss"):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
            raise BundleError(f"{meta_path}: {key} must be a number in [0, 1], got "
                              f"{shown(v)}")
    scale = meta.get("obs_scale")
    if (not isinstance(scale, list) or len(scale) != meta["obs_dim"]
            or not all(isinstance(v, int | float) and not isinstance(v, bool)
                       and bool(np.isfinite(v)) and v > 0 for v in scale)):
        raise BundleError(f"{meta_path}: obs_scale must list obs_dim positive finite numbers")


def _check_net(params, d_in: int, d_out: int, what: str) -> None:
    """An MLP tree of the shapes :func:`mlp` needs, all finite (else a ``ValueError``)."""
    if not isinstance(params, dict) or set(params) != {"scale", "layers"}:
        raise ValueError(f"{what}: not a network (scale, layers)")
    layers = params["layers"]
    if not isinstance(layers, list) or not layers:
        raise ValueError(f"{what}: no layers")
    if np.shape(params["scale"]) != (d_in,):
        raise ValueError(f"{what}: input scale of shape {np.shape(params['scale'])}, "
                         f"expected ({d_in},)")
    width = d_in
    for i, layer in enumerate(layers):
        if not isinstance(layer, dict) or set(layer) != {"w", "b"}:
            raise ValueError(f"{what}: layer {i} is not (w, b)")
        w, b = np.shape(layer["w"]), np.shape(layer["b"])
        if len(w) != 2 or w[0] != width or b != (w[1],):
            raise ValueError(f"{what}: layer {i} of shapes {w}, {b} after width {width}")
        width = w[1]
        if not (np.isfinite(layer["w"]).all() and np.isfinite(layer["b"]).all()):
            raise ValueError(f"{what}: layer {i} holds NaN or inf")
    if width != d_out:
        raise ValueError(f"{what}: {width} outputs, expected {d_out}")
    if not (np.isfinite(params["scale"]).all() and (np.asarray(params["scale"]) != 0).all()):
        raise ValueError(f"{what}: input scale must be finite and non-zero")


class Bundle:
    """A verified bundle: ``meta`` (bundle.json) and the weights as numpy trees.

    A bundle is closed: it reads only the files its (hashed) ``files`` list names, each a plain
    file inside the bundle folder, and every model ``models`` names must be one of them."""

    def __init__(self, root, meta: dict, weights: dict):
        self.root = Path(root)
        self.meta = meta
        self.tau = float(meta["tau"])
        self.num_agents = int(meta["num_agents"])
        self.obs_dim = int(meta["obs_dim"])
        self.switch_interval = int(meta["switch_interval"])
        self.verified = False
        nb, na, d, n = (int(meta["num_behaviors"]), int(meta["num_actions"]), self.obs_dim,
                        self.num_agents)
        self.g = weights["g"]
        self.bcq = weights[BCQ]
        self.behaviors = [_index(weights["behaviors"], k) for k in range(nb)]
        self.selectors = [_index(weights["selectors"], i) for i in range(self.num_agents)]
        _check_net(self.g, d, na, "g")
        _check_net(self.bcq, d, na, BCQ)
        for k, q in enumerate(self.behaviors):
            _check_net(q, d, na, f"behavior {k}")
        for i, sel in enumerate(self.selectors):
            _check_net(sel, n * d, nb, f"selector {i}")

    def read(self, name: str) -> bytes:
        """A member's bytes, checked against its hash in the file list (when the bundle was
        verified), so what is used is what was verified."""
        return read_listed(self.root, self.meta["files"], name, self.verified)

    @classmethod
    def load(cls, path, verify: bool = True) -> Bundle:
        root = Path(path)
        meta_path, meta, files = read_meta_checked(root, FORMAT, VERSION, verify)
        _check_numbers(meta_path, meta)
        _check_models(meta_path, meta, files)
        weights_path = root / "weights.npz"
        weights = read_weights_checked(root, meta, verify)
        if not isinstance(weights, dict):
            raise BundleError(f"{weights_path}: not a tree of named arrays")
        missing = {"g", BCQ, "behaviors", "selectors"} - set(weights)
        if missing:
            raise BundleError(f"{weights_path}: missing {sorted(missing)}")
        try:
            bundle = cls(root, meta, weights)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise BundleError(f"{meta_path}: inconsistent with weights.npz ({exc})") from None
        bundle.verified = verify
        return bundle


class NumpyModels:
    """The policies as numpy functions of a bundle (the default backend of :class:`Agent`)."""

    def __init__(self, bundle: Bundle):
        self.bundle = bundle

    def name(self, kind: str, k: int) -> str:
        """The bundle member a network lives in, as an error names it."""
        return f"{self.bundle.root / 'weights.npz'}: {kind} {k}"

    def behavior(self, k: int, obs):
        # finite weights can still overflow float32 (3e38 x 10): inf and NaN are refused
        # below, not printed as warnings
        with np.errstate(all="ignore"):
            actions, q = bcq_action(self.bundle.behaviors[k], self.bundle.g, self.bundle.tau, obs)
        if not np.isfinite(q).all():
            raise BundleError(f"{self.name('behavior', k)}: Q values of NaN or inf (weights "
                              "that overflow float32)")
        return actions

    def selector_values(self, agent: int, inputs):
        with np.errstate(all="ignore"):  # checked by the Agent (finite)
            return mlp(self.bundle.selectors[agent], inputs)


class Agent:
    """One agent's decision loop (see the module docstring); ``models`` computes the networks
    (numpy by default; :mod:`mbmarl.deploy` passes onnxruntime sessions with the same calls)."""

    def __init__(self, bundle: Bundle, index: int, models=None, switch_interval=None,
                 epsilon: float = 0.0, rng=None):
        n = bundle.num_agents
        if not 0 <= int(index) < n:
            raise BundleError(f"agent index {index} outside 0..{n - 1}")
        interval = bundle.switch_interval if switch_interval is None else int(switch_interval)
        if interval < 1:
            raise BundleError(f"switch interval must be >= 1, got {interval}")
        if not 0.0 <= epsilon <= 1.0:
            raise BundleError(f"epsilon must be in [0, 1], got {epsilon}")
        self.bundle, self.index, self.interval = bundle, int(index), interval
        self.models = models or NumpyModels(bundle)
        self.epsilon = float(epsilon)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.order = (self.index + np.arange(n)) % n  # own state first, then i+1, i+2, ...

    def _state(self, state, what: str):
        """``state [..., obs_dim]`` as float32, finite, of this agent's batch shape."""
        x = np.asarray(state, np.float32)
        want = self.last.shape[:-2] + (self.bundle.obs_dim,)
        if x.shape != want:
            raise BundleError(f"{what} must have shape {want}, got {x.shape}")
        if not np.isfinite(x).all():
            raise BundleError(f"{what} holds NaN or inf")
        return x

    def start(self, states):
        """``states [..., n, obs_dim]``: every agent's launch state. Returns the first action
        (a Python int for one mission, an int64 array for a batch)."""
        states = np.asarray(states, np.float32)
        if states.shape[-2:] != (self.bundle.num_agents, self.bundle.obs_dim):
            raise BundleError(f"start states must end in ({self.bundle.num_agents}, "
                              f"{self.bundle.obs_dim}), got {states.shape}")
        if not np.isfinite(states).all():
            raise BundleError("start states hold NaN or inf")
        self.last = states.copy()
        self.t = 0
        self.behavior = self._pick()
        return self._act(self.last[..., self.index, :])

    def receive(self, sender: int, state, arrived=True) -> None:
        """A message from ``sender``; with a batch, ``arrived [...]`` says where it came."""
        n = self.bundle.num_agents
        if isinstance(sender, bool) or not isinstance(sender, int | np.integer) or not (
            0 <= sender < n
        ):
            raise BundleError(f"sender must be an agent index in 0..{n - 1}, got {sender!r}")
        if sender == self.index:
            return
        state = self._state(state, f"the state received from agent {sender}")
        keep = np.asarray(arrived, bool)[..., None]
        self.last[..., sender, :] = np.where(keep, state, self.last[..., sender, :])

    def decide(self, own_state):
        """The agent's own new reading; returns its next action (a Python int for one mission,
        an int64 array for a batch)."""
        self.last[..., self.index, :] = self._state(own_state, "own state")
        self.t += 1
        if self.t % self.interval == 0:
            self.behavior = self._pick()
        return self._act(self.last[..., self.index, :])

    def _member(self, kind: str, k: int) -> str:
        name = getattr(self.models, "name", None)
        return name(kind, k) if name else f"{self.bundle.root}: {kind} {k}"

    def _pick(self):
        inputs = self.last[..., self.order, :].reshape(*self.last.shape[:-2], -1)
        values = np.asarray(self.models.selector_values(self.index, inputs))
        want = (*inputs.shape[:-1], len(self.bundle.behaviors))
        if values.shape != want:
            raise BundleError(f"{self._member('selector', self.index)}: values of shape "
                              f"{values.shape}, expected {want}")
        if not np.isfinite(values).all():
            raise BundleError(f"{self._member('selector', self.index)}: values of NaN or inf")
        choice = values.argmax(-1)
        if self.epsilon > 0:
            shape = choice.shape
            nb = len(self.bundle.behaviors)
            explore = self.rng.random(shape) < self.epsilon
            choice = np.where(explore, self.rng.integers(0, nb, shape), choice)
        return np.asarray(choice, np.int64)

    def _act(self, obs):
        b = self.behavior
        if b.ndim == 0:
            return int(self._actions(int(b), obs))
        out = np.zeros(b.shape, np.int64)
        for k in np.unique(b):
            where = b == k
            out[where] = self._actions(int(k), obs[where])
        return out

    def _actions(self, k: int, obs):
        """Behavior ``k``'s actions, refused unless one action id per state, each in range:
        a tampered model's 99 is not flown as the last action, nor -5 as the first."""
        a = np.asarray(self.models.behavior(k, obs))
        if a.shape != obs.shape[:-1]:
            raise BundleError(f"{self._member('behavior', k)}: actions of shape {a.shape}, "
                              f"expected {obs.shape[:-1]}")
        return check_actions(a, int(self.bundle.meta["num_actions"]),
                             self._member("behavior", k))


def check_actions(actions, num_actions: int, where: str):
    """``actions`` as int64, refused (naming the first bad one) unless every one is a whole
    number in ``0..num_actions - 1``."""
    a = np.asarray(actions)
    whole = a.dtype.kind in "iu" or (a.dtype.kind == "f" and bool(
        np.isfinite(a).all() and (a == np.round(a)).all()))
    bad = ~((a >= 0) & (a < num_actions)) if whole else np.ones(a.shape, bool)
    if bad.any():
        raise BundleError(f"{where}: action {a[bad].flat[0].item()!r} outside "
                          f"0..{num_actions - 1}")
    return a.astype(np.int64)
