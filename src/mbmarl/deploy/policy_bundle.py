"""A bundle of one searcher with memory (``recurrent`` or ``belief-input``), numpy alone.

``mbmarl export onnx RUN --algorithm recurrent|belief-input --out BUNDLE`` writes::

    BUNDLE/bundle.json   format mbmarl.policy_bundle: the algorithm, the sizes, the sha256 of
                         every file and one hash over all of it
    BUNDLE/weights.npz   policy/...: the GRU network; belief/...: the belief's constants
                         (belief-input only)
    BUNDLE/policy.onnx   the GRU step: (obs, prev_action, h) -> (action, h_next, logits); for
                         belief-input its ``obs`` is the belief's features, which the numpy
                         runtime computes (mbmarl.deploy.belief_runtime)

One network serves every agent (each with its own memory). A bundle is loaded as the MBMARL
bundle is (:mod:`mbmarl.deploy.runtime`): only files its hashed list names, each a plain file
inside the folder, weights refused before inflating when they declare too much, every array
of the shape the runtime needs and finite; anything else is one :class:`BundleError` line.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mbmarl.deploy.bundle_files import (
    MAX_AGENTS,
    BundleError,
    read_listed,
    read_meta_checked,
    read_weights_checked,
    shown,
    whole_numbers,
)
from mbmarl.support.names import (
    ACTORS,
    BCQ,
    BELIEF_INPUT,
    BELIEF_VALUE,
    GRADIENT,
    INFOTAXIS,
    PLANNERS,
    RECURRENT,
    TRACKING_INFOTAXIS,
)

FORMAT = "mbmarl.policy_bundle"
VERSION = 1
ALGORITHMS = (RECURRENT, BELIEF_INPUT)  # a network with memory (an ONNX model)
# PLANNERS (mbmarl.support.names): a model-based searcher's rule (numpy only, no model)
MAX_LATTICE = 4_000_000  # as the encoder's
MAX_BELIEF = 2_000_000  # hypotheses x cells, as the encoder's (and infotaxis's)
BELIEF_EXTRA = 4  # features after the belief image (as the encoder's, tested)
MODEL = "policy.onnx"


def _whole(meta_path, meta, key, lo, hi) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise BundleError(f"{meta_path}: {key} must be a whole number in [{lo}, {hi}], got "
                          f"{shown(v)}")
    return v


def _shape(tree, path: str, want: tuple, where: str):
    node = tree
    for part in path.split("/"):
        if not isinstance(node, dict) or part not in node:
            raise BundleError(f"{where}: missing {path}")
        node = node[part]
    if not isinstance(node, np.ndarray) or node.shape != want:
        raise BundleError(f"{where}: {path} must have shape {want}, got "
                          f"{getattr(node, 'shape', type(node).__name__)}")
    if not np.isfinite(node).all():
        raise BundleError(f"{where}: {path} holds NaN or inf")
    return node


def check_gru(params: dict, d: int, a: int, h: int, where: str) -> None:
    for path, shape in (("scale", (d,)), ("inp/w", (d + a, h)), ("inp/b", (h,)),
                        ("gru/w", (h, 3 * h)), ("gru/u", (h, 3 * h)), ("gru/b", (3 * h,)),
                        ("pi/w", (h, a)), ("pi/b", (a,)), ("v/w", (h, 1)), ("v/b", (1,))):
        _shape(params, path, shape, where)
    if (params["scale"] == 0).any():
        raise BundleError(f"{where}: scale must be non-zero")


def check_belief(consts: dict, feature_dim: int, where: str) -> dict:
    """The belief's constants, of consistent shapes and finite; the integer ones as ints."""
    if not isinstance(consts, dict) or not all(
            isinstance(consts.get(k), np.ndarray) for k in ("cells", "log_q")):
        raise BundleError(f"{where}: missing belief/cells or belief/log_q")
    c = consts["cells"].shape
    k = consts["log_q"].shape
    if len(c) != 2 or c[0] != 3 or not c[1] or len(k) != 1 or not k[0]:
        raise BundleError(f"{where}: belief/cells must be [3, C] and belief/log_q [K]")
    if k[0] * c[1] > MAX_BELIEF:
        raise BundleError(f"{where}: a belief of {k[0]:,} x {c[1]:,} entries (limit "
                          f"{MAX_BELIEF:,})")
    out = {}
    for name, shape in (("cells", c), ("log_q", k), ("wind", (k[0], 3)), ("decay", k),
                        ("log_tau", k), ("r_min", ()), ("sigma", ()), ("outlier", ()),
                        ("log_bg_pos", ()), ("step", ()), ("view_spacing", ()),
                        ("detect2", ()), ("height", ()), ("lattice", (3,)), ("half", (2,))):
        out[name] = _shape(consts, name, shape, where)
    for name in ("r_min", "sigma", "step", "view_spacing", "height"):
        if not out[name] > 0:
            raise BundleError(f"{where}: belief/{name} must be positive")
    if not 0 <= out["outlier"] < 1:
        raise BundleError(f"{where}: belief/outlier must lie in [0, 1)")
    if not out["detect2"] >= 0:  # a squared range: negative would rule out no cell ever
        raise BundleError(f"{where}: belief/detect2 must not be negative, got "
                          f"{float(out['detect2']):g}")
    for name, lo, hi in (("lattice", 1, MAX_LATTICE), ("half", 0, 1 << 10)):
        out[name] = whole_numbers(out[name], lo, hi, f"{where}: belief/{name}")
    if math.prod(int(v) for v in out["lattice"]) > MAX_LATTICE:
        raise BundleError(f"{where}: belief/lattice marks more than {MAX_LATTICE:,} places")
    if math.prod(2 * int(v) + 1 for v in out["half"]) + BELIEF_EXTRA != feature_dim:
        raise BundleError(f"{where}: the belief image does not give feature_dim features")
    return out


def _runtime(algorithm: str):
    """The numpy runtime module of a planner bundle's ``algorithm``."""
    if algorithm == GRADIENT:
        from mbmarl.deploy import gradient_runtime as rt
    elif algorithm in (TRACKING_INFOTAXIS, BELIEF_VALUE):
        from mbmarl.deploy import tracking_runtime as rt
    else:
        from mbmarl.deploy import infotaxis_runtime as rt
    return rt


def planner_agent(algorithm: str):
    """The numpy agent class of a planner bundle's ``algorithm``."""
    rt = _runtime(algorithm)
    return getattr(rt, {GRADIENT: "GradientAgent", INFOTAXIS: "InfotaxisAgent"}.get(
        algorithm, "TrackingAgent"))


def check_planner(algorithm: str, consts, settings, where: str) -> tuple[dict, dict]:
    """A planner bundle's constants and settings, checked by its runtime's rules."""
    return _runtime(algorithm).check_constants(consts, settings, where)


def _check_loss(meta_path, meta) -> None:
    p = meta.get("trained_comm_loss")
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 <= p <= 1.0:
        raise BundleError(f"{meta_path}: trained_comm_loss must be a number in [0, 1], got "
                          f"{shown(p)}")


class PolicyBundle:
    """A verified policy bundle: ``meta``, the GRU ``params`` and (belief-input) the
    ``belief`` constants, all numpy."""

    def __init__(self, root, meta: dict, params: dict, belief: dict | None, planner=None,
                 actor=None):
        self.root, self.meta, self.params, self.belief = Path(root), meta, params, belief
        self.planner = planner  # a planner's (constants, settings)
        self.actor = actor  # maac / reinforce: the agents' networks stacked [n, ...]
        self.algorithm = meta["algorithm"]
        self.num_agents = int(meta["num_agents"])
        self.obs_dim = int(meta["obs_dim"])
        self.num_actions = int(meta["num_actions"])

    def agent(self, index: int = 0):
        """A fresh agent of this bundle (``start`` begins a mission)."""
        from mbmarl.deploy.belief_runtime import BeliefAgent
        from mbmarl.deploy.memory_runtime import MemoryAgent

        if not 0 <= int(index) < self.num_agents:
            raise BundleError(f"agent index {index} outside 0..{self.num_agents - 1}")
        if self.planner is not None:
            return planner_agent(self.algorithm)(*self.planner, index, self.num_agents,
                                                 self.obs_dim)
        if self.actor is not None:
            from mbmarl.deploy.actor_runtime import ActorAgent, agent_params

            out = self.meta["actor_out"]
            params = self.actor if out == BCQ else agent_params(self.actor, int(index))
            return ActorAgent(params, out, index, self.num_agents, self.obs_dim,
                              self.meta.get("tau", 0.0))
        where = f"{self.root / 'weights.npz'}: policy"
        if self.belief is None:
            return MemoryAgent(self.params, where)
        return BeliefAgent(self.belief, self.params, index, self.num_agents, self.obs_dim, where)

    def with_belief(self, belief: dict) -> PolicyBundle:
        """The same bundle with other belief constants (those of another world)."""
        return PolicyBundle(self.root, self.meta, self.params, belief)

    def with_planner(self, planner) -> PolicyBundle:
        """The same bundle with other planner constants (those of another world)."""
        return PolicyBundle(self.root, self.meta, self.params, None, planner)

    def read(self, name: str) -> bytes:
        return read_listed(self.root, self.meta["files"], name)

    @classmethod
    def load(cls, path, verify: bool = True) -> PolicyBundle:
        root = Path(path)
        meta_path, meta, files = read_meta_checked(root, FORMAT, VERSION, verify)
        if meta.get("algorithm") not in ALGORITHMS + PLANNERS + ACTORS:
            raise BundleError(f"{meta_path}: algorithm must be one of "
                              f"{', '.join(ALGORITHMS + PLANNERS + ACTORS)}, got "
                              f"{shown(meta.get('algorithm'))}")
        if meta["algorithm"] in PLANNERS + ACTORS:
            return cls._load_without_model(root, meta_path, meta, verify)
        if meta.get("model") != MODEL or MODEL not in files:
            raise BundleError(f"{meta_path}: model must be {MODEL}, a file of the bundle")
        _whole(meta_path, meta, "num_agents", 1, MAX_AGENTS)
        d = _whole(meta_path, meta, "obs_dim", 1, 1 << 16)
        a = _whole(meta_path, meta, "num_actions", 1, 1 << 16)
        h = _whole(meta_path, meta, "hidden", 1, 1 << 16)
        f = _whole(meta_path, meta, "feature_dim", 1, 1 << 20)
        _check_loss(meta_path, meta)
        if meta["algorithm"] == BELIEF_INPUT:
            cfg = meta.get("belief_config")
            if not isinstance(cfg, dict) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in cfg.values()):
                raise BundleError(f"{meta_path}: belief_config must map names to numbers")
        if meta["algorithm"] == BELIEF_INPUT and d < 4:
            raise BundleError(f"{meta_path}: a belief-input policy reads positions and a "
                              "reading (obs_dim must be at least 4)")
        if meta["algorithm"] == RECURRENT and f != d:
            raise BundleError(f"{meta_path}: a recurrent policy reads the observation "
                              "(feature_dim must equal obs_dim)")
        weights_path = root / "weights.npz"
        tree = read_weights_checked(root, meta, verify)
        if not isinstance(tree, dict) or not isinstance(tree.get("policy"), dict):
            raise BundleError(f"{weights_path}: missing the policy's arrays")
        check_gru(tree["policy"], f, a, h, str(weights_path))
        belief = None
        if meta["algorithm"] == BELIEF_INPUT:
            belief = check_belief(tree.get("belief"), f, str(weights_path))
        return cls(root, meta, tree["policy"], belief)

    @classmethod
    def _load_without_model(cls, root, meta_path, meta, verify) -> PolicyBundle:
        _whole(meta_path, meta, "num_agents", 1, MAX_AGENTS)
        d = _whole(meta_path, meta, "obs_dim", 4, 1 << 16)  # a position and a reading
        a = _whole(meta_path, meta, "num_actions", 1, 1 << 16)
        _check_loss(meta_path, meta)
        weights_path = root / "weights.npz"
        tree = read_weights_checked(root, meta, verify)
        if not isinstance(tree, dict):
            raise BundleError(f"{weights_path}: missing the planner's arrays")
        if meta["algorithm"] in ACTORS:
            from mbmarl.deploy.actor_runtime import check_actors

            actor = check_actors(tree.get("actor"), int(meta["num_agents"]), d, a,
                                 meta.get("actor_out"), str(weights_path))
            tau = meta.get("tau", 0.0)
            if isinstance(tau, bool) or not isinstance(tau, int | float) or not 0 <= tau <= 1:
                raise BundleError(f"{meta_path}: tau must be a number in [0, 1], got "
                                  f"{shown(tau)}")
            return cls(root, meta, {}, None, None, actor)
        consts, settings = check_planner(meta["algorithm"], tree.get(meta["algorithm"]),
                                         meta.get("planner"), str(weights_path))
        if consts["moves"].shape[0] != a:
            raise BundleError(f"{weights_path}: {consts['moves'].shape[0]} moves, the bundle "
                              f"says {a} actions")
        return cls(root, meta, {}, None, (consts, settings))
