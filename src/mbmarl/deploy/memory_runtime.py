"""The robot side of the searcher with memory (:mod:`mbmarl.algos.recurrent`), numpy alone.

The GRU policy's step as numpy, the same operations as the JAX policy, and an agent that
carries its memory (the GRU state and its last action) from one decision to the next::

    agent = MemoryAgent(params)             # the trained network, as numpy arrays
    action = agent.start(own_state)         # a new mission: empty memory
    while not done:
        ...move by `action`, read the sensor -> own_state...
        action = agent.decide(own_state)

It needs no messages. Every call also takes arrays with leading batch axes (many missions at
once). Like :mod:`mbmarl.deploy.runtime` it imports numpy and the standard library only.
"""

from __future__ import annotations

import numpy as np

from mbmarl.deploy.bundle_files import BundleError


def _sigmoid(x):
    with np.errstate(over="ignore"):  # exp(-x) of a very negative x is inf: the gate is 0
        return np.float32(1) / (np.float32(1) + np.exp(-x))


def gru_step(params: dict, h, obs, prev_action):
    """``(h [..., H], obs [..., D], prev_action [...]) -> (h', logits [..., A])``, as
    :func:`mbmarl.algos.recurrent.gru_step` (an action id of A, "no action yet", is no one-hot)."""
    num_actions = params["pi"]["w"].shape[1]
    prev = np.asarray(prev_action)
    onehot = (prev[..., None] == np.arange(num_actions)).astype(np.float32)
    x = np.concatenate([np.asarray(obs, np.float32) / params["scale"], onehot], axis=-1)
    x = np.maximum(x @ params["inp"]["w"] + params["inp"]["b"], np.float32(0))
    g = params["gru"]
    xs = np.split(x @ g["w"] + g["b"], 3, axis=-1)
    hs = np.split(h @ g["u"], 3, axis=-1)
    z = _sigmoid(xs[0] + hs[0])
    r = _sigmoid(xs[1] + hs[1])
    cand = np.tanh(xs[2] + r * hs[2])
    h = (np.float32(1) - z) * h + z * cand
    return h.astype(np.float32), h @ params["pi"]["w"] + params["pi"]["b"]


def check_state(state, dim: int, what: str, batch=None) -> np.ndarray:
    """``state [..., dim]`` as float64, refused (:class:`BundleError`) unless finite and of
    that size (and of the ``batch`` axes, where given): a NaN reading is no observation."""
    try:
        x = np.asarray(state, np.float64)
    except (TypeError, ValueError):
        raise BundleError(f"{what} is not an array of numbers") from None
    if x.ndim < 1 or x.shape[-1] != dim or (batch is not None and x.shape[:-1] != batch):
        want = f"(..., {dim})" if batch is None else str((*batch, dim))
        raise BundleError(f"{what} must have shape {want}, got {x.shape}")
    if not np.isfinite(x).all():
        raise BundleError(f"{what} holds NaN or inf")
    return x


def check_step(h, logits, where: str) -> None:
    """A decision's memory and logits, refused unless finite (weights that overflow float32
    give NaN, and NaN's argmax would fly action 0)."""
    if not (np.isfinite(logits).all() and np.isfinite(h).all()):
        raise BundleError(f"{where}: a decision of NaN or inf logits or memory (weights that "
                          "overflow float32)")


class MemoryAgent:
    """One agent's decisions with memory: greedy (the first best action on ties)."""

    def __init__(self, params: dict, where: str = "the policy"):
        self.params = {k: ({kk: np.asarray(vv, np.float32) for kk, vv in v.items()}
                           if isinstance(v, dict) else np.asarray(v, np.float32))
                       for k, v in params.items()}
        self.hidden = self.params["gru"]["u"].shape[0]
        self.num_actions = self.params["pi"]["w"].shape[1]
        self.obs_dim = self.params["scale"].shape[0]
        self.where = where
        self.h = self.prev = None

    def start(self, own_state):
        x = check_state(own_state, self.obs_dim, "own state")
        batch = x.shape[:-1]
        self.h = np.zeros((*batch, self.hidden), np.float32)
        self.prev = np.full(batch, self.num_actions, np.int64)
        return self.decide(x)

    def decide(self, own_state):
        if self.h is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        x = check_state(own_state, self.obs_dim, "own state", self.h.shape[:-1])
        return self.step(x)

    def step(self, x):
        """One decision on checked inputs ``x``: the memory moves on, the action returned."""
        with np.errstate(all="ignore"):  # overflow is refused by check_step, not printed
            h, logits = gru_step(self.params, self.h, x, self.prev)
        check_step(h, logits, self.where)
        self.h, self.prev = h, logits.argmax(-1).astype(np.int64)
        return self.prev if self.prev.ndim else int(self.prev)
