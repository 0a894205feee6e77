"""The robot side of the belief-input searcher (:mod:`mbmarl.algos.belief_input`), numpy alone.

The agent keeps its belief about the source as the compiled encoder does (the same constants,
the same operations in float32) and feeds the policy's GRU (:mod:`mbmarl.deploy.
memory_runtime`)::

    agent = BeliefAgent(constants, params, index=i)
    for sender, state in launch_messages:    # the others' launch states, as they arrive
        agent.receive(sender, state)
    action = agent.start(own_state)          # a new mission: a flat belief, empty memory
    while not done:
        ...move by `action`, read the sensor -> own_state...
        for sender, state in messages:       # the others' states (position, reading) this step
            agent.receive(sender, state)
        action = agent.decide(own_state)

A state is the agent's observation: position in the box's frame and the reading. What was
received since the last decision is fused at the next ``start`` or ``decide`` (so a mission's
first decision fuses the launch states that arrived). A message that does not arrive changes
nothing; each place's reading is fused once (the first sender
on a place, by index, among the new ones). Imports numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.memory_runtime import MemoryAgent, check_state
from mbmarl.deploy.plume_numpy import PLUME_LIKELIHOOD, log_likelihood
from mbmarl.deploy.plume_numpy import log_ndtr as log_ndtr  # its home before the planner

READING_FLOOR = 1e-5  # as the compiled encoder's


class BeliefEncoder:
    """One agent's belief and the features the policy reads. The joint belief is kept in log
    space in float32, as the compiled encoder keeps it, and normalized once per decision."""

    def __init__(self, consts: dict):
        c = {k: np.asarray(v) for k, v in consts.items()}
        f32 = np.float32
        self.plume = {k: c[k].astype(f32) for k in PLUME_LIKELIHOOD}  # the reading's model
        self.cells = self.plume["cells"]
        self.k, self.n_cells = c["log_q"].shape[0], self.cells.shape[1]
        self.step, self.view = float(c["step"]), float(c["view_spacing"])
        self.detect2, self.height = float(c["detect2"]), float(c["height"])
        self.lattice = [int(v) for v in c["lattice"]]
        self.half = [int(v) for v in c["half"]]
        self.bins = [2 * h + 1 for h in self.half]
        self.logb = self.visited = None

    def start(self):
        self.logb = np.full((self.k, self.n_cells), -math.log(self.k * self.n_cells), np.float32)
        self.visited = set()

    def place(self, pos) -> int:
        ijk = [min(max(int(np.round(float(v) / self.step)), 0), n - 1)
               for v, n in zip(pos, self.lattice, strict=True)]
        return (ijk[0] * self.lattice[1] + ijk[1]) * self.lattice[2] + ijk[2]

    def log_likelihood(self, x, y):
        """``[K, C]`` as :func:`mbmarl.algos.plume_belief.log_likelihood`."""
        return log_likelihood(self.plume, x, float(y))

    def update(self, records, own):
        """Fuse ``records`` ([(sender, state)], in sender order, own included) that bring a new
        place, then rule out the cells within the detection range of ``own`` (the position)."""
        for _, state in sorted(records, key=lambda r: r[0]):
            at = self.place(state[:3])
            if at in self.visited:
                continue
            self.visited.add(at)
            self.logb = self.logb + self.log_likelihood(state[:3], float(state[3]))
        d = self.cells - np.asarray(own, np.float32)[:, None]
        near = (d * d).sum(0) <= self.detect2
        self.logb[:, near] = np.float32(-1e30)

    def features(self, x, y):
        """Normalizes the belief, then: the image, height, entropy, reading, position."""
        top = self.logb.max()
        w = np.exp(self.logb - top)
        marginal = w.sum(0, dtype=np.float64)
        total = marginal.sum()
        self.logb -= np.float32(top + math.log(total))
        mass = marginal / total
        lm = np.log(np.maximum(mass, 1e-300))
        x = np.asarray(x, np.float64)
        ij = np.round((self.cells[:2] - x[:2, None]) / self.view).astype(np.int64)
        ij = np.clip(ij, -np.asarray(self.half)[:, None], np.asarray(self.half)[:, None])
        flat = (ij[0] + self.half[0]) * self.bins[1] + ij[1] + self.half[1]
        image = np.bincount(flat, weights=mass, minlength=self.bins[0] * self.bins[1])
        dz = float((mass * (self.cells[2] - x[2])).sum()) / self.height
        entropy = -float((mass * lm).sum()) / max(math.log(self.n_cells), 1.0)
        reading = math.log(max(float(y), READING_FLOOR) / READING_FLOOR) / -math.log(READING_FLOOR)
        return np.concatenate([np.sqrt(image), [dz, entropy, reading, x[2] / self.height]]
                              ).astype(np.float32)


def message(agent, sender, state) -> tuple[int, np.ndarray]:
    """``(sender, state)`` of a message to ``agent`` (its ``index``, ``num_agents`` or None,
    ``obs_dim``), checked: a sender ``0..num_agents - 1`` other than the agent, a state of
    ``obs_dim`` finite numbers; a ``BundleError`` line otherwise."""
    n = agent.num_agents
    if isinstance(sender, bool) or not isinstance(sender, int | np.integer) or (
            n is not None and not 0 <= sender < n) or sender < 0:
        top = "" if n is None else f" in 0..{n - 1}"
        raise BundleError(f"sender must be an agent index{top}, got {sender!r}")
    if int(sender) == agent.index:
        raise BundleError(f"agent {agent.index} received a message from itself")
    return int(sender), check_state(state, agent.obs_dim,
                                    f"the state received from agent {sender}", ())


class BeliefAgent:
    """One agent: its belief (own and received readings) and the GRU policy over it, greedy.

    Every state is checked before it touches the belief (a ``BundleError`` otherwise): of
    ``obs_dim`` finite numbers, from a sender ``0..num_agents - 1`` (when given) other than
    this agent."""

    def __init__(self, consts: dict, params: dict, index: int = 0, num_agents=None,
                 obs_dim: int = 4, where: str = "the policy"):
        self.encoder = BeliefEncoder(consts)
        self.policy = MemoryAgent(params, where)
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)
        self.inbox: list = []

    def receive(self, sender: int, state) -> None:
        self.inbox.append(message(self, sender, state))

    def start(self, own_state):
        own = check_state(own_state, self.obs_dim, "own state", ())
        self.encoder.start()
        p = self.policy
        p.h = np.zeros(p.hidden, np.float32)
        p.prev = np.asarray(p.num_actions, np.int64)
        return self.decide(own)

    def decide(self, own_state):
        if self.encoder.logb is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        own = check_state(own_state, self.obs_dim, "own state", ())
        self.encoder.update([(self.index, own), *self.inbox], own[:3])
        self.inbox = []
        return int(self.policy.step(self.encoder.features(own[:3], own[3])))
