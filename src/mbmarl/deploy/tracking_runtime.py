"""The robot side of the searchers of OTTO's source-tracking world
(:mod:`mbmarl.envs.source_tracking`), numpy alone: infotaxis and space-aware infotaxis
(:mod:`mbmarl.algos.tracking_infotaxis`) and the belief-value searcher
(:mod:`mbmarl.algos.belief_value`), one agent::

    agent = TrackingAgent(constants, settings)   # the bundle's hit table (and value network)
    action = agent.start(own_state)              # a new mission: a flat belief
    while not done:
        ...move by `action`, count the hits -> own_state...
        for sender, state in messages:           # the others' states this step
            agent.receive(sender, state)
        action = agent.decide(own_state)

A state is an agent's observation: its cell ``(x, y, z)`` from the grid's corner (unused axes
0) and the hits just received (-1: it is on the source; -2: it ended stuck). What was received
since the last decision is fused with the agent's own record at the next ``start`` or
``decide``, in sender order, as the compiled searchers fuse it
(:func:`mbmarl.algos.tracking_infotaxis.fuse`): a lost message withholds evidence, a sender on
the source puts the whole belief on its cell. The operations are the compiled ones in float32,
in the same order where the order shows (the largest cell's entropy term from the others'
mass, 1 - p_end summed from the other cells); summation order within an array may differ, so
two moves scored within float32's rounding of each other may be ordered differently. The
value network's first layer reads only the part of the egocentric window the grid covers
(the rest is zero). Imports numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.deploy.actor_runtime import _check_mlp
from mbmarl.deploy.belief_runtime import message
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.memory_runtime import check_state

F32 = np.float32
EPS = F32(1e-10)  # OTTO's EPSILON, as tracking_infotaxis.EPS
FOUND, STOPPED = -1, -2  # a finished sender's hits, as mbmarl.envs.source_tracking's
SETTINGS = {"ndim": int, "Ngrid": int, "space_aware": bool, "tie_tolerance": float,
            "value": bool}
# a belief-value bundle's move until a hit has reached the agent and once the source found has
# (BeliefValueConfig.before_hit, after_found; bundles written before them have none: "value")
BEFORE_HIT = ("value", "space-aware")
OPTIONAL = ("before_hit", "after_found")
MAX_WINDOW = 4_000_000  # as the world's: (2 Ngrid - 1)^ndim x Nhits


def _setting(settings, where):
    keys = set(settings) - set(OPTIONAL) if isinstance(settings, dict) else None
    if keys != set(SETTINGS) or not all(
            type(settings[k]) is t or (t is float and type(settings[k]) is int)
            for k, t in SETTINGS.items()):
        raise BundleError(f"{where}: planner settings must be exactly "
                          + ", ".join(f"{k} ({t.__name__})" for k, t in SETTINGS.items())
                          + " (and before_hit, after_found, strings, for a value network)")
    s = {**dict.fromkeys(OPTIONAL, "value"), **settings}
    for k in OPTIONAL:
        if s[k] not in BEFORE_HIT or (s[k] != "value" and not s["value"]):
            raise BundleError(f"{where}: {k} must be one of {', '.join(BEFORE_HIT)} with a "
                              f"value network, got {s[k]!r}")
    if s["ndim"] not in (1, 2, 3):
        raise BundleError(f"{where}: ndim must be 1, 2 or 3, got {s['ndim']}")
    if not 3 <= s["Ngrid"] <= 4097 or s["Ngrid"] % 2 == 0:
        raise BundleError(f"{where}: Ngrid must be an odd number in 3..4097, got {s['Ngrid']}")
    tol = s["tie_tolerance"]
    if not (math.isfinite(tol) and 0 <= tol < 1):
        raise BundleError(f"{where}: tie_tolerance must lie in [0, 1), got {tol}")
    s["tie_tolerance"] = float(tol)
    return s


def check_constants(consts, settings, where: str) -> tuple[dict, dict]:
    """``(constants, settings)``: the hit table ``[Nhits, (2 Ngrid - 1)] * ndim`` of
    probabilities, the moves (a unit step along each axis, -axis then +axis), with ``value``
    the value network ``window -> ... -> 1``; a :class:`BundleError` line otherwise."""
    s = _setting(settings, where)
    nd, n = s["ndim"], s["Ngrid"]
    table = consts.get("table") if isinstance(consts, dict) else None
    side = 2 * n - 1
    if not isinstance(table, np.ndarray) or table.ndim != nd + 1 or \
            table.shape[1:] != (side,) * nd or not 2 <= table.shape[0]:
        raise BundleError(f"{where}: table must be an array [Nhits >= 2] + "
                          f"{[side] * nd}, got {getattr(table, 'shape', None)}")
    if table.size > MAX_WINDOW:
        raise BundleError(f"{where}: a hit table of {table.size:,} entries (limit "
                          f"{MAX_WINDOW:,})")
    if not np.isfinite(table).all() or (table < 0).any() or (table > 1).any():
        raise BundleError(f"{where}: table must hold probabilities in [0, 1]")
    moves = consts.get("moves")
    want = np.zeros((2 * nd, 3), F32)
    for a in range(2 * nd):
        want[a, a // 2] = 2 * (a % 2) - 1
    if not isinstance(moves, np.ndarray) or moves.shape != want.shape or \
            not np.array_equal(moves, want):
        raise BundleError(f"{where}: moves must be the {2 * nd} unit steps along the axes "
                          "(-x, +x, ...)")
    out = {"table": table.astype(F32), "moves": moves}
    if s["value"]:
        out["value"] = _check_mlp(consts.get("value"), (), side**nd, 1, f"{where}: value")
        if not (out["value"]["scale"] > 0).all():
            raise BundleError(f"{where}: value/scale must be positive")
    elif "value" in consts:
        raise BundleError(f"{where}: a value network, but the settings say value = false")
    return out, s


def entropy_bits(p):
    """``[H]`` OTTO's entropy in bits of each normalized ``p [H, ...]`` (as
    :func:`mbmarl.algos.tracking_infotaxis.entropy_bits`)."""
    flat = p.reshape(p.shape[0], -1)
    top = flat.argmax(-1)
    others = flat.copy()
    others[np.arange(len(flat)), top] = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(others > EPS, others * np.log2(np.where(others > EPS, others, 1)),
                      0).sum(-1, dtype=F32)
        eps = np.clip(others.sum(-1, dtype=F32), 0, F32(0.5))
        v = flat.max(-1)
        settled = -(1 - eps) * np.log1p(-eps) / F32(math.log(2))
        spread = np.where(v > EPS, -v * np.log2(np.where(v > EPS, v, 1)), 0)
    return (h + np.where(v > 0.5, settled, spread)).astype(F32)


def softplus(x):
    return np.logaddexp(x, F32(0)).astype(F32)


class TrackingAgent:
    """One agent's exact belief over the source's cell and its move by the heuristic's score
    (``value`` false) or by one-step lookahead through the value network."""

    def __init__(self, consts: dict, settings: dict, index: int = 0, num_agents=None,
                 obs_dim: int = 4, cache=None):
        self.c, self.s = consts, settings
        self.nd, self.n = settings["ndim"], settings["Ngrid"]
        self.nhits = int(consts["table"].shape[0])
        self.num_actions = 2 * self.nd
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)
        if self.obs_dim < 4:
            raise BundleError("a source-tracking agent reads a cell and its hits (obs_dim 4)")
        ax = np.abs(np.arange(-(self.n - 1), self.n))
        self.manhattan = sum(np.meshgrid(*([ax] * self.nd), indexing="ij")).astype(F32)
        self.belief, self.inbox, self.heard, self.found = None, {}, False, False

    def _record(self, state, what: str, own: bool):
        x = np.round(state[: self.nd]).astype(np.int64)
        h = int(F32(state[3]))
        if (x < 0).any() or (x >= self.n).any():
            raise BundleError(f"{what}: cell {x.tolist()} outside the grid 0..{self.n - 1}")
        low = 0 if own else STOPPED
        if not low <= h < self.nhits:
            raise BundleError(f"{what}: {state[3]:g} hits, outside {low}..{self.nhits - 1}"
                              + (" (an agent on the source has nothing to decide)"
                                 if own and h == FOUND else ""))
        return x, h

    def receive(self, sender: int, state) -> None:
        sender, state = message(self, sender, state)
        self.inbox[sender] = self._record(state, f"the state received from agent {sender}",
                                          False)

    def start(self, own_state) -> int:
        self.belief = np.full((self.n,) * self.nd, F32(1.0 / self.n**self.nd), F32)
        self.heard = self.found = False
        return self.decide(own_state)

    def decide(self, own_state) -> int:
        if self.belief is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        own = check_state(own_state, self.obs_dim, "own state", ())
        records, self.inbox = {**self.inbox, self.index: self._record(own, "own state", True)}, {}
        b, found = self.belief, None
        for j in sorted(records):
            xj, hj = records[j]
            self.heard |= hj >= 1 or hj == FOUND
            self.found |= hj == FOUND
            if hj >= 0:
                b = b * self._likelihood(xj)[hj]
            elif hj == FOUND and found is None:
                found = xj
        if found is not None:
            b = np.zeros_like(b)
            b[tuple(found)] = 1
            self.belief = b
        else:
            self.belief = self._normalize(b)
        return self._choose(records[self.index][0])

    # ---- the model's arithmetic (tracking_infotaxis's, in numpy) ----------------------------

    def _window(self, arr, y, lead: int):
        """The slice of a ``(2 N - 1)``-sided array centred on the source offset of ``y``."""
        idx = tuple(slice(self.n - 1 - int(y[i]), 2 * self.n - 1 - int(y[i]))
                    for i in range(self.nd))
        return arr[(slice(None),) * lead + idx]

    def _likelihood(self, y):
        return self._window(self.c["table"], y, 1)  # [Nhits, N...]: 0 at y

    def _normalize(self, b):
        z = b.sum(dtype=F32)
        return (b / z).astype(F32) if z > EPS else b

    def _after_move(self, y):
        b = self.belief
        rest = b.copy()
        rest[tuple(y)] = 0
        total = b.sum(dtype=F32)
        p_miss = F32(rest.sum(dtype=F32) / total) if total > EPS else F32(0)
        post = self._normalize(rest)[None] * self._likelihood(y)
        axes = tuple(range(1, self.nd + 1))
        p_hit = post.sum(axes, dtype=F32)
        scale = np.where(p_hit > EPS, p_hit, F32(1)).reshape((-1,) + (1,) * self.nd)
        return p_miss, p_hit, (post / scale).astype(F32)

    def _landings(self, x):
        ys = x[None] + self.c["moves"][:, : self.nd].astype(np.int64)
        ok = ((ys >= 0) & (ys < self.n)).all(-1)
        return np.clip(ys, 0, self.n - 1), ok

    def _score(self, y, aware: bool):
        p_miss, p_hit, post = self._after_move(y)
        if p_miss < EPS:
            return F32(-EPS)  # the source is surely there
        h = entropy_bits(post)
        if aware:
            dist = self._window(self.manhattan, y, 0)
            d = (post * dist[None]).reshape(len(post), -1).sum(-1, dtype=F32)
            v = (d + F32(0.5) * np.expm1(h * F32(math.log(2)))).astype(F32)
            with np.errstate(divide="ignore", invalid="ignore"):
                val = np.where(v > 0, np.log2(np.maximum(v, F32(1e-30))), v)
        else:
            val = h
        return F32(p_miss * (np.where(p_hit > EPS, p_hit, 0) * val).sum(dtype=F32))

    def _lookahead(self, x):
        """``[A]`` Q(a) = 1 + (1 - p_end) sum_h P(h) V(b'_{a,h}) (inf off the grid): every
        move's posteriors on one canvas, the part of the window their grids cover, and one
        product through the network (outside the grid the window is zero)."""
        ys, ok = self._landings(x)
        q = np.full(len(ys), np.inf, F32)
        after = {a: self._after_move(ys[a]) for a in np.flatnonzero(ok)}
        need = [a for a, r in after.items() if r[0] >= EPS]
        for a in after:
            if after[a][0] < EPS:
                q[a] = 1  # the source is surely there
        if not need:
            return q
        n, side, net = self.n, 2 * self.n - 1, self.c["value"]
        off = n - 1 - ys[need, : self.nd]  # [k, nd] where each move's grid sits in its window
        lo, hi = off.min(0), off.max(0) + n
        region = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        canvas = np.zeros((len(need), self.nhits) + tuple(int(v) for v in hi - lo), F32)
        for j, a in enumerate(need):
            at = tuple(slice(int(o - v), int(o - v) + n) for o, v in zip(off[j], lo, strict=True))
            canvas[(j, slice(None)) + at] = after[a][2]
        scale = net["scale"].reshape((side,) * self.nd)[region]
        w1 = net["layers"][0]["w"].reshape((side,) * self.nd + (-1,))[region]
        inp = (canvas / scale).reshape(len(need) * self.nhits, -1)
        act = inp @ w1.reshape(inp.shape[1], -1) + net["layers"][0]["b"]
        for layer in net["layers"][1:]:
            act = np.maximum(act, 0) @ layer["w"] + layer["b"]
        v = (F32(1) + softplus(act[:, 0].astype(F32))).reshape(len(need), self.nhits)
        for j, a in enumerate(need):
            p_miss, p_hit, _ = after[a]
            q[a] = F32(1) + p_miss * (np.where(p_hit > EPS, p_hit, 0) * v[j]).sum(dtype=F32)
        return q

    def _choose(self, x) -> int:
        ys, ok = self._landings(x)
        heuristic = ((not self.heard and self.s.get("before_hit") == "space-aware")
                     or (self.found and self.s.get("after_found") == "space-aware"))
        network = self.s["value"] and not heuristic
        if network:
            q = self._lookahead(x)
            if not np.isfinite(q[ok]).all():
                raise BundleError("a lookahead of NaN or inf values (weights that overflow "
                                  "float32)")
            return int(np.argmin(q))
        aware = self.s["space_aware"] or self.s["value"]  # a value bundle's heuristic
        vals = np.array([self._score(y, aware) if good else np.inf
                         for y, good in zip(ys, ok, strict=True)], F32)
        best = vals.min()
        return int(np.argmax(vals - best < max(EPS, F32(self.s["tie_tolerance"]) * abs(best))))
