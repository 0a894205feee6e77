"""The robot side of the belief-input searcher (:mod:`mbmarl.algos.belief_input`), numpy alone.

The agent keeps its belief about the source as the compiled encoder does (the same constants,
the same operations in float32) and feeds the policy's GRU (:mod:`mbmarl.deploy.
memory_runtime`)::

    agent = BeliefAgent(constants, params, index=i)
    action = agent.start(own_state)          # a new mission: a flat belief, empty memory
    while not done:
        ...move by `action`, read the sensor -> own_state...
        for sender, state in messages:       # the others' states (position, reading) this step
            agent.receive(sender, state)
        action = agent.decide(own_state)

A state is the agent's observation: position in the box's frame and the reading. A message
that does not arrive changes nothing; each place's reading is fused once (the first sender
on a place, by index, among the new ones). Imports numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.deploy.memory_runtime import MemoryAgent, gru_step

READING_FLOOR = 1e-5  # as the compiled encoder's
_LOG_2PI = 0.5 * math.log(2 * math.pi)


def log_ndtr(z):
    """``log Phi(z)``, finite far into the lower tail: erfc by Numerical Recipes' Chebyshev
    fit (fractional error below 1.2e-7 everywhere), whose logarithm is taken in closed form."""
    z = np.asarray(z, np.float64)
    x = np.abs(z) / math.sqrt(2.0)
    t = 1.0 / (1.0 + 0.5 * x)
    poly = (-1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (
        -0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (
            -0.82215223 + t * 0.17087277)))))))))
    log_erfc = np.log(t) - x * x + poly  # log erfc(|z| / sqrt 2)
    lower = math.log(0.5) + log_erfc  # z < 0: Phi = erfc / 2
    upper = np.log1p(-0.5 * np.exp(log_erfc))  # z >= 0: Phi = 1 - erfc / 2
    return np.where(z < 0, lower, upper)


def _logsumexp(a, axis=None):
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if axis is None else np.squeeze(out, axis)


class BeliefEncoder:
    """One agent's belief and the features the policy reads."""

    def __init__(self, consts: dict):
        c = {k: np.asarray(v) for k, v in consts.items()}
        self.c = c
        self.cells = c["cells"].astype(np.float64)
        self.k, self.n_cells = c["log_q"].shape[0], self.cells.shape[1]
        self.lattice = c["lattice"].astype(np.int64)
        self.stride = np.array([self.lattice[1] * self.lattice[2], self.lattice[2], 1])
        self.half = c["half"].astype(np.int64)
        self.bins = 2 * self.half + 1
        self.logb = self.visited = None

    def start(self):
        self.logb = np.full((self.k, self.n_cells), -math.log(self.k * self.n_cells))
        self.visited = set()

    def place(self, pos) -> int:
        ijk = np.clip(np.round(np.asarray(pos, np.float64) / float(self.c["step"])), 0,
                      self.lattice - 1).astype(np.int64)
        return int((ijk * self.stride).sum())

    def log_likelihood(self, x, y):
        """``[K, C]`` as :func:`mbmarl.algos.plume_belief.log_likelihood`."""
        c = self.c
        d = np.asarray(x, np.float64)[:, None] - self.cells  # [3, C]
        r_min = float(c["r_min"])
        r = np.maximum(np.sqrt((d * d).sum(0)), r_min)
        along = c["wind"].astype(np.float64) @ d  # [K, C]
        mu = -c["decay"][:, None] * (r - along) + np.log(r_min / r) + c["log_q"][:, None]
        mu = np.maximum(mu, -80.0)
        lt = c["log_tau"].astype(np.float64)[:, None]
        sigma, eps = float(c["sigma"]), float(c["outlier"])
        if y > 0:
            ly = math.log(max(float(y), 1e-30))
            zz = (ly - mu) / sigma
            model = np.where(ly >= lt, -0.5 * zz * zz - math.log(sigma) - _LOG_2PI, -np.inf)
            log_bg = float(c["log_bg_pos"])
        else:
            model = log_ndtr((lt - mu) / sigma)
            log_bg = math.log(0.5)
        if eps > 0:
            model = np.logaddexp(math.log1p(-eps) + model, math.log(eps) + log_bg)
        return np.maximum(model, -1e30)

    def update(self, records, own):
        """Fuse ``records`` ([(sender, state)], in sender order, own included) that bring a new
        place, then rule out the cells within the detection range of ``own`` (the position)."""
        for _, state in sorted(records, key=lambda r: r[0]):
            at = self.place(state[:3])
            if at in self.visited:
                continue
            self.visited.add(at)
            self.logb = self.logb + self.log_likelihood(state[:3], float(state[3]))
        d = self.cells - np.asarray(own, np.float64)[:, None]
        near = (d * d).sum(0) <= float(self.c["detect2"])
        self.logb = np.where(near[None], -1e30, self.logb)
        self.logb = self.logb - _logsumexp(self.logb)

    def features(self, x, y):
        c = self.c
        lm = _logsumexp(self.logb, axis=0)
        lm = lm - _logsumexp(lm)
        mass = np.exp(lm)
        x = np.asarray(x, np.float64)
        ij = np.round((self.cells[:2] - x[:2, None]) / float(c["view_spacing"])).astype(np.int64)
        flat = (ij[0] + self.half[0]) * self.bins[1] + ij[1] + self.half[1]
        image = np.bincount(flat, weights=mass, minlength=int(self.bins.prod()))
        dz = (mass * (self.cells[2] - x[2])).sum() / float(c["height"])
        entropy = -(mass * lm).sum() / max(math.log(self.n_cells), 1.0)
        reading = math.log(max(float(y), READING_FLOOR) / READING_FLOOR) / -math.log(READING_FLOOR)
        return np.concatenate([np.sqrt(image), [dz, entropy, reading],
                               x / c["scale_pos"]]).astype(np.float32)


class BeliefAgent:
    """One agent: its belief (own and received readings) and the GRU policy over it, greedy."""

    def __init__(self, consts: dict, params: dict, index: int = 0):
        self.encoder = BeliefEncoder(consts)
        self.policy = MemoryAgent(params)
        self.index = int(index)
        self.inbox: list = []

    def receive(self, sender: int, state) -> None:
        if int(sender) == self.index:
            raise ValueError(f"agent {self.index} received a message from itself")
        self.inbox.append((int(sender), np.asarray(state, np.float64)))

    def start(self, own_state):
        self.encoder.start()
        p = self.policy
        p.h = np.zeros(p.hidden, np.float32)
        p.prev = np.asarray(p.num_actions, np.int64)
        return self.decide(own_state)

    def decide(self, own_state):
        if self.encoder.logb is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        own = np.asarray(own_state, np.float64)
        self.encoder.update([(self.index, own), *self.inbox], own[:3])
        self.inbox = []
        x = self.encoder.features(own[:3], own[3])
        p = self.policy
        p.h, logits = gru_step(p.params, p.h, x, p.prev)
        p.prev = np.asarray(logits.argmax(-1), np.int64)
        return int(p.prev)
