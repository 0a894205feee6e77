"""The robot side of inferred-plume infotaxis (:mod:`mbmarl.algos.infotaxis`), numpy alone.

Each agent keeps its joint belief over the plume's hypotheses and the source's cells as the
compiled searcher does (the same constants, the same operations in float32: the module
:mod:`mbmarl.deploy.plume_numpy`) and takes the move of least expected (space-aware)
entropy::

    agent = InfotaxisAgent(constants, settings, index=i, num_agents=n)
    action = agent.start(own_state)          # a new mission: a flat belief, nothing fused
    while not done:
        ...move by `action`, read the sensor -> own_state...
        for sender, state in messages:       # the others' states (position, reading) this step
            agent.receive(sender, state)
        action = agent.decide(own_state)

A state is the agent's observation: its position in the box's frame and the reading, in the
sensor's own units (the default belief integrates the release out). What was received since
the last decision is fused at the next ``start`` or ``decide``, each field point's reading once
(the first sender on a point, by index); a lost message changes nothing. Exact ties between
moves are broken by a draw of ``rng`` (or the ``tie`` a caller passes: the simulator passes the
compiled evaluation's). Imports numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.deploy import plume_numpy as pn
from mbmarl.deploy.belief_runtime import message
from mbmarl.deploy.bundle_files import BundleError, whole_numbers
from mbmarl.deploy.memory_runtime import check_state

F32 = np.float32
NEG = F32(-1e30)
PLUME = ("cells", "r_min", "wind", "decay", "log_q", "log_tau", "sigma", "outlier", "edges",
         "log_bg_pos")  # plume_belief.Plume's fields
SETTINGS = {"plan": int, "bins": int, "marginal": bool, "space_aware": bool,
            "aware_offset": float, "stay": bool}
MAX_BELIEF = 2_000_000  # hypotheses x cells, as the compiled searcher's
MAX_POINTS = 4_000_000
CACHE_ENTRIES = 32  # places' plumes and zeros kept (a step's records, for every receiver)


def _need(consts, name, shape, where):
    v = consts.get(name) if isinstance(consts, dict) else None
    if not isinstance(v, np.ndarray) or (shape is not None and v.shape != shape):
        want = "" if shape is None else f" of shape {shape}"
        got = "missing" if v is None else f"shape {getattr(v, 'shape', None)}"
        raise BundleError(f"{where}: infotaxis/{name} must be an array{want}, got {got}")
    return v


def check_constants(consts, settings, where: str) -> tuple[dict, dict]:
    """``(constants, settings)`` of consistent shapes, finite, the integer ones as ints; a
    :class:`BundleError` line otherwise."""
    if not isinstance(settings, dict) or set(settings) != set(SETTINGS) or not all(
            type(settings[k]) is t or (t is float and type(settings[k]) is int)
            for k, t in SETTINGS.items()):
        raise BundleError(f"{where}: planner must give {', '.join(SETTINGS)} (whole numbers, "
                          "true/false and a number)")
    s = dict(settings)
    if not s["bins"] >= 1 or not s["plan"] >= 1 or not math.isfinite(s["aware_offset"]):
        raise BundleError(f"{where}: planner's bins and plan must be >= 1 and aware_offset "
                          "finite")
    cells = _need(consts, "cells", None, where)
    log_q = _need(consts, "log_q", None, where)
    if cells.ndim != 2 or cells.shape[0] != 3 or log_q.ndim != 1 or not cells.shape[1] \
            or not log_q.shape[0]:
        raise BundleError(f"{where}: infotaxis/cells must be [3, C] and infotaxis/log_q [K]")
    k, c = log_q.shape[0], cells.shape[1]
    if k * c > MAX_BELIEF:
        raise BundleError(f"{where}: a belief of {k:,} x {c:,} entries (limit {MAX_BELIEF:,})")
    points = _need(consts, "points", None, where)
    moves = _need(consts, "moves", None, where)
    if points.ndim != 2 or points.shape[1] != 3 or not 1 <= points.shape[0] <= MAX_POINTS \
            or moves.ndim != 2 or moves.shape[1] != 3 or not moves.shape[0]:
        raise BundleError(f"{where}: infotaxis/points must be [N, 3] and infotaxis/moves [A, 3]")
    n = points.shape[0]
    out = {"cells": cells, "log_q": log_q, "points": points, "moves": moves}
    for name, shape in (("r_min", ()), ("wind", (k, 3)), ("decay", (k,)), ("log_tau", (k,)),
                        ("sigma", ()), ("outlier", ()), ("edges", (s["bins"] + 1,)),
                        ("log_bg_pos", ()), ("step_size", ()), ("upper", (3,)),
                        ("detect2", ()), ("lut_shape", (3,)), ("cell", (3,)), ("table", None)):
        out[name] = _need(consts, name, shape, where)
    for name in ("r_min", "sigma", "step_size"):
        if not out[name] > 0:
            raise BundleError(f"{where}: infotaxis/{name} must be positive")
    if not 0 <= out["outlier"] < 1 or not out["detect2"] >= 0 or not (out["cell"] > 0).all() \
            or (out["upper"] < 0).any():
        raise BundleError(f"{where}: infotaxis/outlier must lie in [0, 1), detect2 and upper "
                          "not be negative, cell be positive")
    out["lut_shape"] = whole_numbers(out["lut_shape"], 1, MAX_POINTS,
                                     f"{where}: infotaxis/lut_shape")
    if out["table"].shape != (int(np.prod(out["lut_shape"])),):
        raise BundleError(f"{where}: infotaxis/table must hold one point per lookup cell")
    out["table"] = whole_numbers(out["table"], 0, n - 1, f"{where}: infotaxis/table")
    if "reach" in consts:
        out["reach"] = whole_numbers(_need(consts, "reach", (n, c), where), 0, 255,
                                     f"{where}: infotaxis/reach").astype(np.uint8)
    return out, s


class InfotaxisPlanner:
    """One agent's belief (hypotheses x cells, in log space) and its planning, as
    ``infotaxis_controller``'s ``fuse`` and ``choose_move``."""

    def __init__(self, consts: dict, settings: dict, cache: dict | None = None):
        self.c, self.s = consts, settings
        self.cache = {} if cache is None else cache
        self.p = {k: consts[k] for k in PLUME}
        self.k, self.n_cells = consts["log_q"].shape[0], consts["cells"].shape[1]
        self.num_actions = consts["moves"].shape[0]
        self.logb = self.visited = self.stats = None

    def start(self) -> None:
        self.logb = np.full((self.k, self.n_cells), -F32(math.log(self.k * self.n_cells)), F32)
        self.visited = np.zeros(self.c["points"].shape[0], bool)
        self.stats = pn.Stats(self.k, self.n_cells) if self.s["marginal"] else None

    def snap(self, pos):
        """The point index of a position ``[3]`` (an int), or of positions ``[..., 3]``."""
        c = self.c
        ijk = np.floor(np.asarray(pos, F32) / c["cell"]).astype(np.int64)
        ijk = np.clip(ijk, 0, c["lut_shape"] - 1)
        shape = c["lut_shape"]
        at = c["table"][(ijk[..., 0] * shape[1] + ijk[..., 1]) * shape[2] + ijk[..., 2]]
        return int(at) if at.ndim == 0 else at

    def landings(self, at: int) -> np.ndarray:
        """``[A]``: where each move from point ``at`` lands (``plume.land``)."""
        c = self.c
        want = c["points"][at] + c["moves"] * c["step_size"]
        tol = F32(1e-4) * c["step_size"]
        out = ((want < -tol) | (want > c["upper"] + tol)).any(-1)
        to = self.snap(np.clip(want, 0, c["upper"]))
        return np.where(out, at, to) if self.s["stay"] else to

    def fuse(self, records, own) -> np.ndarray:
        """Fuse ``records`` ([(sender, state)], own included) that bring a new point, rule out
        the cells in range of ``own`` (the position): the ``[K]`` log masses of hypotheses."""
        used, seen = [], set()
        for _, state in sorted(records, key=lambda r: r[0]):
            at = self.snap(state[:3])
            if self.visited[at] or at in seen:
                continue
            seen.add(at)
            used.append(state)
        p = self.p
        if used:
            if self.stats is not None:
                mus = np.stack([self._cached(st[:3], "plume") for st in used])
                gain, self.stats = pn.marginal_gain(
                    p, self.stats, mus, [st[3] for st in used],
                    lambda s: self._cached(used[s][:3], "zero", mus[s]))
            else:
                gain = sum(pn.log_likelihood(p, st[:3], float(st[3])) for st in used)
            self.logb = (self.logb + gain).astype(F32)
            self.visited[list(seen)] = True
        logb = np.where(pn.near(p, own, self.c["detect2"])[None], NEG, self.logb)
        mass = pn.logsumexp(logb, axis=-1)
        total = pn.logsumexp(mass)
        self.logb = (logb - total).astype(F32)
        return (mass - total).astype(F32)

    def _cached(self, x, what: str, mu=None):
        """The unit release's log plume at ``x`` (``plume``) or a zero's increment there
        (``zero``): a place's readings never change, so agents that share ``cache`` (a team
        in the simulator) compute each once for every receiver."""
        key = (np.asarray(x, F32).tobytes(), what)
        hit = self.cache.get(key)
        if hit is None:
            hit = (pn.log_mean_conc(self.p, x) if what == "plume"
                   else pn.zero_increment(self.p, mu))
            self.cache[key] = hit
            while len(self.cache) > CACHE_ENTRIES:
                self.cache.pop(next(iter(self.cache)))
        return hit

    def _most_probable(self, mass):
        m = min(self.s["plan"], self.k)
        if m >= self.k:
            return np.arange(self.k), self.p, self.logb
        idx = np.argsort(-mass, kind="stable")[:m]  # lax.top_k: ties to the lower index
        p = dict(self.p, wind=self.p["wind"][idx], decay=self.p["decay"][idx],
                 log_q=self.p["log_q"][idx], log_tau=self.p["log_tau"][idx])
        return idx, p, (self.logb[idx] - pn.logsumexp(mass[idx])).astype(F32)

    def values(self, own, mass) -> np.ndarray:
        """``[A]``: each move's expected entropy (or the space-aware objective) after it."""
        c, s = self.c, self.s
        to = self.landings(self.snap(own))
        idx, p, logb = self._most_probable(mass)
        b = np.exp(logb)
        vals = np.empty(len(to), F32)
        for a, t in enumerate(to):
            xa = c["points"][t]
            rest = np.where(pn.near(self.p, xa, c["detect2"])[None], F32(0), b)
            po = (pn.marginal_outcome_probs(p, self.stats, idx, xa, s["bins"])
                  if self.stats is not None else pn.outcome_probs(p, xa))
            post = (rest[None] * po).sum(1)
            weight, h = _spread(post)
            marginal = rest.sum(0)
            w_seen, h_seen = _spread(marginal)
            if s["space_aware"]:
                dist = self._distance(xa, t)
                val, val_seen = (_aware(post, weight, h, dist, s["aware_offset"]),
                                 _aware(marginal, w_seen, h_seen, dist, s["aware_offset"]))
            else:
                val, val_seen = h, h_seen
            vals[a] = w_seen * val_seen if self.visited[t] else (weight * val).sum()
        return vals

    def _distance(self, xa, t):
        if "reach" in self.c:
            return self.c["reach"][t].astype(F32)
        cl = self.c["cells"]
        return ((np.abs(F32(xa[0]) - cl[0]) + np.abs(F32(xa[1]) - cl[1])
                 + np.abs(F32(xa[2]) - cl[2])) / self.c["step_size"]).astype(F32)


def _spread(weights):
    z = weights.sum(-1)
    safe = np.maximum(z, F32(1e-30))
    s = (weights * np.log(np.maximum(weights, F32(1e-37)))).sum(-1)
    return z, np.where(z > 0, np.log(safe) - s / safe, F32(0)).astype(F32)


def _aware(w, z, h, dist, offset):
    mean_d = (w * dist).sum(-1) / np.maximum(z, F32(1e-30))
    v = mean_d + F32(2.0) ** (h / F32(math.log(2)) - 1) + F32(offset)
    return np.where(v > 0, np.log2(np.maximum(v, F32(1e-30))), v).astype(F32)


class InfotaxisAgent:
    """One agent: its belief (own and received readings) and its infotactic move.

    Every state is checked before it touches the belief (a ``BundleError`` otherwise): of
    ``obs_dim`` finite numbers, from a sender ``0..num_agents - 1`` other than this agent."""

    def __init__(self, consts: dict, settings: dict, index: int = 0, num_agents=None,
                 obs_dim: int = 4, rng=None, cache: dict | None = None):
        self.planner = InfotaxisPlanner(consts, settings, cache)
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.inbox: list = []

    def receive(self, sender: int, state) -> None:
        self.inbox.append(message(self, sender, state))

    def start(self, own_state, tie=None):
        check_state(own_state, self.obs_dim, "own state", ())
        self.planner.start()
        return self.decide(own_state, tie)

    def decide(self, own_state, tie=None) -> int:
        """The move after fusing the own state and what arrived; ``tie [A]``: the uniform draws
        that break exact ties (default: ``rng``'s)."""
        pl = self.planner
        if pl.logb is None:
            raise ValueError("decide before start: a mission begins with start(own_state)")
        own = check_state(own_state, self.obs_dim, "own state", ())
        mass = pl.fuse([(self.index, own), *self.inbox], own[:3])
        self.inbox = []
        vals = pl.values(own[:3], mass)
        tie = self.rng.uniform(size=vals.shape) if tie is None else np.asarray(tie)
        return int(np.argmin(vals + F32(1e-6) * tie.astype(F32)))
