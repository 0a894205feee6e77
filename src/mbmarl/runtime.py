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

import hashlib
import json
from pathlib import Path

import numpy as np

from mbmarl.algos.registry import BCQ

FORMAT = "mbmarl.bundle"
VERSION = 1
NEG = np.float32(-1e9)  # the masked value of a non-admitted action, as in training


class BundleError(ValueError):
    """A bundle that cannot be used (missing file, mismatched hash, wrong format)."""


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def bundle_hash(meta: dict) -> str:
    """The bundle's identity: one hash over bundle.json's content (its ``hash`` key aside),
    which lists every file's sha256, so a change to any file or any setting shows."""
    content = {k: v for k, v in meta.items() if k != "hash"}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


# ---- the networks ----------------------------------------------------------------------------


def mlp(params: dict, x):
    """The library's MLP (:func:`mbmarl.nets.apply_mlp`): scale, then ReLU layers, linear out."""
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


def _unflatten(arrays: dict) -> dict:
    tree: dict = {}
    for key, val in arrays.items():
        node = tree
        *path, leaf = key.split("/")
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = val
    return listify(tree)


def listify(node):
    """Dicts keyed '0', '1', ... back to lists (the flat ``a/0/w`` keys of an ``.npz``)."""
    if not isinstance(node, dict):
        return node
    node = {k: listify(v) for k, v in node.items()}
    if node and all(k.isdigit() for k in node):
        return [node[str(i)] for i in range(len(node))]
    return node


def _index(tree, i: int):
    if isinstance(tree, dict):
        return {k: _index(v, i) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_index(v, i) for v in tree]
    return tree[i]


# ---- the bundle ------------------------------------------------------------------------------


class Bundle:
    """A verified bundle: ``meta`` (bundle.json) and the weights as numpy trees."""

    def __init__(self, root, meta: dict, weights: dict):
        self.root = Path(root)
        self.meta = meta
        self.tau = float(meta["tau"])
        self.num_agents = int(meta["num_agents"])
        self.obs_dim = int(meta["obs_dim"])
        self.switch_interval = int(meta["switch_interval"])
        nb = int(meta["num_behaviors"])
        self.g = weights["g"]
        self.bcq = weights[BCQ]
        self.behaviors = [_index(weights["behaviors"], k) for k in range(nb)]
        self.selectors = [_index(weights["selectors"], i) for i in range(self.num_agents)]

    @classmethod
    def load(cls, path, verify: bool = True) -> Bundle:
        root = Path(path)
        meta_path = root / "bundle.json"
        if not meta_path.is_file():
            raise BundleError(f"{root}: not a bundle (no bundle.json)")
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise BundleError(f"{meta_path}: unreadable ({exc.__class__.__name__})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise BundleError(f"{meta_path}: not an {FORMAT} file")
        if meta.get("version") != VERSION:
            raise BundleError(f"{meta_path}: bundle version {meta.get('version')!r}, "
                              f"this runtime reads version {VERSION}")
        files = meta.get("files")
        if not isinstance(files, dict) or "weights.npz" not in files:
            raise BundleError(f"{meta_path}: no file list with weights.npz")
        if verify:
            verify_files(root, meta)
        try:
            with np.load(root / "weights.npz", allow_pickle=False) as npz:
                arrays = {k: np.asarray(npz[k], np.float32) for k in npz.files}
        except Exception as exc:  # zip and npy errors come in many types
            raise BundleError(f"{root / 'weights.npz'}: unreadable "
                              f"({exc.__class__.__name__})") from None
        weights = _unflatten(arrays)
        missing = {"g", BCQ, "behaviors", "selectors"} - set(weights)
        if missing:
            raise BundleError(f"{root / 'weights.npz'}: missing {sorted(missing)}")
        try:
            return cls(root, meta, weights)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise BundleError(f"{meta_path}: inconsistent with weights.npz ({exc})") from None


def verify_files(root: Path, meta: dict) -> None:
    if meta.get("hash") != bundle_hash(meta):
        raise BundleError(f"{root}: bundle.json does not match its hash (edited?)")
    for name, digest in meta["files"].items():
        path = root / name
        if not path.is_file():
            raise BundleError(f"{root}: {name} is missing")
        if sha256_file(path) != digest:
            raise BundleError(f"{root}: {name} does not match its hash in bundle.json")


class NumpyModels:
    """The policies as numpy functions of a bundle (the default backend of :class:`Agent`)."""

    def __init__(self, bundle: Bundle):
        self.bundle = bundle

    def behavior(self, k: int, obs):
        return bcq_action(self.bundle.behaviors[k], self.bundle.g, self.bundle.tau, obs)[0]

    def selector_values(self, agent: int, inputs):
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

    def start(self, states):
        """``states [..., n, obs_dim]``: every agent's launch state. Returns the first action."""
        states = np.asarray(states, np.float32)
        if states.shape[-2:] != (self.bundle.num_agents, self.bundle.obs_dim):
            raise BundleError(f"start states must end in ({self.bundle.num_agents}, "
                              f"{self.bundle.obs_dim}), got {states.shape}")
        self.last = states.copy()
        self.t = 0
        self.behavior = self._pick()
        return self._act(self.last[..., self.index, :])

    def receive(self, sender: int, state, arrived=True) -> None:
        """A message from ``sender``; with a batch, ``arrived [...]`` says where it came."""
        if sender == self.index:
            return
        state = np.asarray(state, np.float32)
        keep = np.asarray(arrived, bool)[..., None]
        self.last[..., sender, :] = np.where(keep, state, self.last[..., sender, :])

    def decide(self, own_state):
        """The agent's own new reading; returns its next action."""
        self.last[..., self.index, :] = np.asarray(own_state, np.float32)
        self.t += 1
        if self.t % self.interval == 0:
            self.behavior = self._pick()
        return self._act(self.last[..., self.index, :])

    def _pick(self):
        inputs = self.last[..., self.order, :].reshape(*self.last.shape[:-2], -1)
        choice = self.models.selector_values(self.index, inputs).argmax(-1)
        if self.epsilon > 0:
            shape = choice.shape
            nb = len(self.bundle.behaviors)
            explore = self.rng.random(shape) < self.epsilon
            choice = np.where(explore, self.rng.integers(0, nb, shape), choice)
        return np.asarray(choice, np.int64)

    def _act(self, obs):
        b = self.behavior
        if b.ndim == 0:
            return np.asarray(self.models.behavior(int(b), obs), np.int64)
        out = np.zeros(b.shape, np.int64)
        for k in np.unique(b):
            where = b == k
            out[where] = self.models.behavior(int(k), obs[where])
        return out
