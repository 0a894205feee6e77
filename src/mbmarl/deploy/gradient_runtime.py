"""The robot side of gradient ascent (:func:`mbmarl.algos.gradient.gradient_ascent`), numpy
alone: the same probe, step-back and cast rule on the agent's own readings, one agent::

    agent = GradientAgent(moves)             # the bundle's moves [A, 3], in (+axis, -axis) pairs
    action = agent.start(own_state)
    while not done:
        ...move by `action`, read the sensor -> own_state...
        action = agent.decide(own_state)     # receive(sender, state) is accepted and unused

Its random choices (the next direction to probe, a new heading when a cast is blocked) are
Gumbel draws over the moves from ``rng``, or the ``draws [2, A]`` a caller passes: the
simulator passes the compiled evaluation's. Imports numpy and the standard library only.
"""

from __future__ import annotations

import numpy as np

from mbmarl.deploy.belief_runtime import message
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.memory_runtime import check_state

CAST, PROBE, RETURN = 0, 1, 2  # as the compiled rule's


def check_constants(consts, settings, where: str) -> tuple[dict, dict]:
    """``({"moves": [A, 3]}, {})``: moves in pairs, each the other's opposite (the rule steps
    back by ``a ^ 1``); a :class:`BundleError` line otherwise."""
    moves = consts.get("moves") if isinstance(consts, dict) else None
    if not isinstance(moves, np.ndarray) or moves.ndim != 2 or moves.shape[1] != 3 \
            or not moves.shape[0] or moves.shape[0] % 2:
        raise BundleError(f"{where}: gradient/moves must be an array [A, 3] of an even A")
    if not np.allclose(moves[0::2], -moves[1::2]):
        raise BundleError(f"{where}: gradient/moves must come in (+axis, -axis) pairs")
    if settings not in (None, {}):
        raise BundleError(f"{where}: gradient ascent takes no planner settings")
    return {"moves": moves}, {}


def _pick(gumbel, allowed):
    """An allowed index by the largest Gumbel draw (any index when none is allowed)."""
    return int(np.argmax(np.where(allowed | ~allowed.any(), gumbel, -np.inf)))


class GradientAgent:
    """One agent's probe / step-back / cast state over its own readings."""

    def __init__(self, consts: dict, settings=None, index: int = 0, num_agents=None,
                 obs_dim: int = 4, rng=None):
        self.num_actions = int(consts["moves"].shape[0])
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.mode = None

    def receive(self, sender: int, state) -> None:
        message(self, sender, state)  # checked as every agent checks it; the rule reads none

    def start(self, own_state, draws=None) -> int:
        own = check_state(own_state, self.obs_dim, "own state", ())
        self.mode, self.last_action, self.anchor = RETURN, 0, np.float32(own[3])
        self.tried = np.zeros(self.num_actions, bool)
        self.last_pos = own[:3].copy()
        return self.decide(own, draws)

    def decide(self, own_state, draws=None) -> int:
        if self.mode is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        own = check_state(own_state, self.obs_dim, "own state", ())
        g = (self.rng.gumbel(size=(2, self.num_actions)) if draws is None
             else np.asarray(draws, np.float64))
        pos, c = own[:3], np.float32(own[3])
        blocked = bool(np.all(pos == self.last_pos))
        last, opposite = self.last_action, self.last_action ^ 1
        probing, casting = self.mode == PROBE, self.mode == CAST
        improved = probing and c > self.anchor
        probe_failed = probing and not improved
        go_back = probe_failed and not blocked
        found = casting and c > 0
        cast_on = casting and not found and not blocked
        cast_turn = casting and not found and blocked
        choose = self.mode == RETURN or (probe_failed and blocked) or found
        tried = self.tried.copy()
        if probe_failed:
            tried[last] = True
        if improved:
            tried = np.arange(self.num_actions) == opposite
        if found:
            tried[:] = False
        anchor = c if (improved or self.mode == RETURN or found) else self.anchor
        if choose and tried.all() and anchor > 0:  # a local maximum: probe all again
            tried[:] = False
        pick = _pick(g[0], ~tried)
        to_cast = choose and not anchor > 0
        turn = _pick(g[1], np.arange(self.num_actions) != last)
        if improved:
            action, mode = last, PROBE
        elif go_back:
            action, mode = opposite, RETURN
        elif to_cast or cast_turn:
            action, mode = turn, CAST
        elif cast_on:
            action, mode = last, CAST
        elif choose:
            action, mode = pick, PROBE
        else:
            action, mode = last, self.mode
        self.mode, self.last_action, self.anchor = mode, int(action), np.float32(anchor)
        self.tried, self.last_pos = tried, pos.copy()
        return int(action)
