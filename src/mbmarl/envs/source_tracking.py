"""OTTO's source-tracking POMDP (Loisy & Eloy 2022, C0PEP0D/otto; Vergassola, Villermaux &
Shraiman 2007's model of odour hits), 1-D to 3-D: a world where published numbers exist.

**The world.** A cubic grid of ``Ngrid`` cells per axis (odd), the agent's step is one cell
(dx). A source sits in one cell; each step the agent moves one cell along one axis (actions
as OTTO numbers them: ``2 * axis`` is -axis, ``2 * axis + 1`` is +axis; a move off the grid
leaves the agent where it was) and then receives a number of *hits*, drawn from a Poisson law
whose mean depends on its distance d (in cells, the ``norm``) to the source:

- 1-D: mu(d) = mu0 exp(1 - d / lambda);  2-D: mu(d) = mu0 K0(d / lambda) / K0(1);
- 3-D: mu(d) = mu0 (lambda / d) exp(1 - d / lambda),

with lambda = ``lambda_over_dx`` (the dispersion length over the step) and mu0, the mean
number of hits at distance lambda, set by ``R_dt`` (the emission rate times the time step)
and the agent's radius a = dx / 2, as OTTO sets them. The hits are capped: ``Nhits`` values,
the last one meaning "Nhits - 1 or more". The episode ends when the agent steps onto the
source (success), after ``max_steps`` or when the agent is stuck (below).

**Initialization, OTTO's protocol.** The agent starts in the middle cell. Its first hit h0 is
drawn from the distribution of a first hit *given that it is at least 1*, for a source
anywhere in an unbounded space (a sum over shells of radius 1 .. 1000 lambda); the source is
then drawn from the prior given h0: uniform over every cell but the start, times the
likelihood of h0 there (OTTO's ``draw_source`` mode). ``Ngrid`` and ``Nhits``, when not
given, are set as OTTO sets them: the smallest grid that holds the source with probability
1 - 1e-3 after any first hit; ``Nhits = ceil(mu(1) + sqrt(mu(1))) + 1``.

**Observation**: ``(x, y, z, hits)`` per agent, the position in cells from the grid's corner
(unused axes 0) and the hits just received; never the source. An agent that has stepped onto
the source reports ``FOUND`` (-1) hits from then on (it receives none there), one that ended
stuck ``STOPPED`` (-2): a teammate that fuses the records it receives must not read a finished
agent's frozen last state as new evidence every step. **Reward**: -1 per step (the
searcher's cost is its arrival time). **Stuck**: OTTO's evaluation ends an episode as a failure
when the agent is back where it was two steps before more than 8 times in a row
(``stuck_limit``; 0 turns it off). Several agents search for one source, each with its own
hits; the first agent's h0 is drawn as above, the others' from the likelihood given the source.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.envs.base import MultiAgentEnv
from mbmarl.support.errors import INT_LIMIT, InputError

NORMS = ("Euclidean", "Manhattan", "Chebyshev")
FOUND, STOPPED = -1, -2  # the hits a finished agent reports: on the source, ended stuck
STUCK_LIMIT = 8  # OTTO's evaluate.py: more than 8 repeated back-and-forth visits is a failure
P_SOURCE_OUT = 1e-3  # OTTO's autoset of Ngrid
MAX_WINDOW = 4_000_000  # cells of the likelihood window (2 Ngrid - 1)^ndim x Nhits


def _check(ndim, lambda_over_dx, R_dt, norm):
    for what, v in (("lambda_over_dx", lambda_over_dx), ("R_dt", R_dt)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(f"source-tracking: {what} must be a finite number, got {v!r}")
    if ndim not in (1, 2, 3):
        raise InputError(f"source-tracking: ndim must be 1, 2 or 3, got {ndim!r}")
    if lambda_over_dx < 1.0 or lambda_over_dx > 1e3:
        raise InputError(f"source-tracking: lambda_over_dx must be in 1..1000 (OTTO: >= 1), "
                          f"got {lambda_over_dx}")
    if not 0.0 < R_dt <= 1e3:
        raise InputError(f"source-tracking: R_dt must be in (0, 1000] (OTTO: > 0), got {R_dt}")
    if norm not in NORMS:
        raise InputError(f"source-tracking: norm must be one of {', '.join(NORMS)}, got {norm!r}")


def check_physics(lambda_over_dx=None, R_dt=None):
    """A spec's physics, checked before anything is built (``None``: OTTO's default, 2.0)."""
    _check(2, 2.0 if lambda_over_dx is None else lambda_over_dx,
           2.0 if R_dt is None else R_dt, "Euclidean")
    return (None if lambda_over_dx is None else float(lambda_over_dx),
            None if R_dt is None else float(R_dt))


class Physics:
    """The hit model of one (ndim, lambda_over_dx, R_dt, norm), in float64 on the host."""

    def __init__(self, ndim: int, lambda_over_dx: float, R_dt: float, norm: str = "Euclidean"):
        _check(ndim, lambda_over_dx, R_dt, norm)
        self.ndim, self.lam, self.R_dt, self.norm = ndim, float(lambda_over_dx), float(R_dt), norm
        from scipy.special import k0

        a_over_lambda = 1.0 / (2.0 * self.lam)  # the agent's radius a = dx / 2
        if ndim == 1:
            mu0 = math.exp(-1) / (1.0 - a_over_lambda)
        elif ndim == 2:
            mu0 = float(k0(1.0)) / math.log(1.0 / a_over_lambda)
        else:
            mu0 = a_over_lambda * math.exp(-1)
        self.mu0 = mu0 * self.R_dt

    def mean_hits(self, d):
        """mu(d) for distances ``d`` in cells (d = 0 read as 1, as OTTO does)."""
        from scipy.special import k0

        d = np.where(np.asarray(d, float) == 0, 1.0, np.asarray(d, float))
        x = d / self.lam
        if self.ndim == 1:
            shape = np.exp(1.0 - x)
        elif self.ndim == 2:
            shape = k0(x) / k0(1.0)
        else:
            shape = np.exp(1.0 - x) / x
        return self.mu0 * shape

    def hit_probs(self, mu, nhits: int):
        """``[nhits, *mu.shape]``: P(h | mu) for h < nhits - 1, the rest lumped in the last."""
        from scipy.stats import poisson

        mu = np.asarray(mu, float)
        p = np.stack([poisson.pmf(h, mu) for h in range(nhits - 1)])
        return np.concatenate([p, np.maximum(0.0, 1.0 - p.sum(0))[None]])

    def ball_volume(self, r):
        half = {"Manhattan": 1.0, "Euclidean": 0.5, "Chebyshev": 0.0}[self.norm]
        return (2 * math.gamma(half + 1) * r) ** self.ndim / math.gamma(self.ndim * half + 1)

    def _shells(self):
        r = np.arange(1, int(1000 * self.lam), dtype=float)
        return r, self.ball_volume(r + 0.5) - self.ball_volume(r - 0.5)

    def auto_nhits(self) -> int:
        mu1 = float(self.mean_hits(1.0))
        return int(math.ceil(mu1 + math.sqrt(mu1))) + 1

    def initial_hit_probs(self, nhits: int) -> np.ndarray:
        """P(h0 = h | h0 >= 1) for a source anywhere in an unbounded space."""
        r, shell = self._shells()
        p = (self.hit_probs(self.mean_hits(r), nhits) * shell).sum(1)
        p[0] = 0.0
        p = np.maximum(p, 0.0)
        return p / p.sum()

    def auto_ngrid(self, nhits: int) -> int:
        r, shell = self._shells()
        probs = self.hit_probs(self.mean_hits(r), nhits)
        n = 0
        for h in range(1, nhits):
            ball = np.cumsum(probs[h] * shell)
            where = int(np.argwhere(1 - ball / ball[-1] < P_SOURCE_OUT)[0, 0])
            n = max(n, 2 * (where + 1) + 1)
        return n

    def stop_t(self, ngrid: int) -> int:
        """OTTO's evaluate.py step limit (``STOP_t`` when not given)."""
        if self.ndim == 1:
            return int(round(4 * ngrid))
        if self.mu0 < 1e-3:
            return 10 * ngrid**self.ndim
        scale = 1.0 / math.sqrt(self.mu0) if self.mu0 < 1 else 1.0
        return int(round(5 * 10**self.ndim * self.lam * scale))

    def distances(self, ngrid: int) -> np.ndarray:
        """``[(2 Ngrid - 1)] * ndim``: the norm of every offset -(Ngrid-1) .. Ngrid-1."""
        ax = np.arange(-(ngrid - 1), ngrid, dtype=float)
        grids = np.meshgrid(*([ax] * self.ndim), indexing="ij")
        if self.norm == "Manhattan":
            return sum(np.abs(g) for g in grids)
        if self.norm == "Chebyshev":
            return np.max(np.abs(np.stack(grids)), axis=0)
        return np.sqrt(sum(g * g for g in grids))


class TrackingParams(NamedTuple):
    hit_table: jax.Array  # [Nhits, (2N-1)^ndim] P(h | source offset), zero at offset 0
    initial_hit: jax.Array  # [Nhits] P(h0), h0 >= 1
    max_steps: jax.Array
    stuck_limit: jax.Array  # 0: never stuck


class TrackingAgent(NamedTuple):
    pos: jax.Array  # [n, ndim] int32 cells
    hit: jax.Array  # [n] int32 the hits just received
    source: jax.Array  # [n, ndim] int32 (the same for every agent; never observed)
    prev: jax.Array  # [n, ndim] the position one step before ``pos``
    repeats: jax.Array  # [n] steps in a row back where it was two steps before


class SourceTrackingEnv(MultiAgentEnv):
    """OTTO's source-tracking world; parameters named as OTTO names them."""

    obs_dim = 4
    renders = False  # no plume field to draw (--plot / --video are refused)

    def __init__(self, num_agents: int = 1, ndim: int = 2, lambda_over_dx: float = 2.0,
                 R_dt: float = 2.0, Ngrid: int | None = None, Nhits: int | None = None,
                 norm: str = "Euclidean", max_steps: int | None = None,
                 stuck_limit: int = STUCK_LIMIT):
        self.physics = Physics(ndim, lambda_over_dx, R_dt, norm)
        for what, v, low in (("num_agents", num_agents, 1), ("Ngrid", Ngrid, 3),
                             ("Nhits", Nhits, 2), ("max_steps", max_steps, 1),
                             ("stuck_limit", stuck_limit, 0)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int)
                                  or not low <= v < INT_LIMIT):
                raise InputError(f"source-tracking: {what} must be an integer >= {low}, "
                                  f"got {v!r}")
        self.ndim, self.num_agents = ndim, num_agents
        self.name = "source-tracking" if ndim == 2 else f"source-tracking-{ndim}d"
        self.lambda_over_dx, self.R_dt, self.norm = float(lambda_over_dx), float(R_dt), norm
        self.Nhits = int(Nhits) if Nhits is not None else self.physics.auto_nhits()
        n = self.physics.auto_ngrid(self.Nhits) if Ngrid is None else int(Ngrid)
        self.Ngrid = (n // 2) * 2 + 1  # odd, as OTTO makes it
        if self.Nhits * (2 * self.Ngrid - 1) ** ndim > MAX_WINDOW:
            raise InputError(f"source-tracking: a grid of {self.Ngrid}^{ndim} cells with "
                              f"{self.Nhits} hit values is too large (limit {MAX_WINDOW:,})")
        self.num_actions = 2 * ndim
        self.mu0_Poisson = self.physics.mu0
        self.stop_t = self.physics.stop_t(self.Ngrid)
        self.max_steps = self.stop_t if max_steps is None else int(max_steps)
        self.stuck_limit = int(stuck_limit)
        self.action_names = [f"{s}{ax}" for ax in "xyz"[:ndim] for s in "-+"]

    @cached_property
    def tables(self):
        """``(hit table [Nhits, (2N-1)^ndim], initial-hit probabilities [Nhits])`` in float64."""
        d = self.physics.distances(self.Ngrid)
        table = self.physics.hit_probs(self.physics.mean_hits(d), self.Nhits)
        centre = (self.Ngrid - 1,) * self.ndim
        table[(slice(None), *centre)] = 0.0  # the source's own cell: the agent is on it
        return table, self.physics.initial_hit_probs(self.Nhits)

    def describe(self) -> dict:
        return {**super().describe(), "ndim": self.ndim, "lambda_over_dx": self.lambda_over_dx,
                "R_dt": self.R_dt, "Ngrid": self.Ngrid, "Nhits": self.Nhits, "norm": self.norm,
                "mu0_Poisson": self.mu0_Poisson, "max_steps": self.max_steps,
                "stuck_limit": self.stuck_limit}

    def default_params(self) -> TrackingParams:
        table, init = self.tables
        return TrackingParams(
            hit_table=jnp.asarray(table, jnp.float32),
            initial_hit=jnp.asarray(init, jnp.float32),
            max_steps=jnp.asarray(self.max_steps, jnp.int32),
            stuck_limit=jnp.asarray(self.stuck_limit, jnp.int32),
        )

    def obs_scale(self) -> np.ndarray:
        return np.array([self.Ngrid] * 3 + [max(self.Nhits - 1, 1)], np.float32)

    def likelihood(self, table, at):
        """``[Nhits, N, ..., N]``: P(h | source in each cell) for an agent at ``at [ndim]``."""
        n = self.Ngrid
        start = (0, *[n - 1 - at[i] for i in range(self.ndim)])
        return jax.lax.dynamic_slice(table, start, (table.shape[0],) + (n,) * self.ndim)

    def _draw_hits(self, key, table, pos, source):
        offset = source - pos + (self.Ngrid - 1)  # [n, ndim]
        probs = table[(slice(None), *[offset[:, i] for i in range(self.ndim)])]  # [Nhits, n]
        return jax.random.categorical(key, jnp.log(probs.T), axis=-1).astype(jnp.int32)

    def _reset_agents(self, key, params):
        k_h0, k_src, k_hits = jax.random.split(key, 3)
        n, nd = self.Ngrid, self.ndim
        start = jnp.full((nd,), n // 2, jnp.int32)
        h0 = jax.random.categorical(k_h0, jnp.log(params.initial_hit)).astype(jnp.int32)
        prior = self.likelihood(params.hit_table, start)[h0]  # 0 at the start cell
        flat = jax.random.categorical(k_src, jnp.log(prior.reshape(-1)))
        source = jnp.stack(jnp.unravel_index(flat, (n,) * nd)).astype(jnp.int32)
        pos = jnp.broadcast_to(start, (self.num_agents, nd))
        src = jnp.broadcast_to(source, (self.num_agents, nd))
        hits = self._draw_hits(k_hits, params.hit_table, pos, src).at[0].set(h0)
        far = jnp.full_like(pos, -1)
        return TrackingAgent(pos, hits, src, far, jnp.zeros(self.num_agents, jnp.int32))

    def _move(self, key, agent: TrackingAgent, actions, params):
        axis, sign = actions // 2, 2 * (actions % 2) - 1
        step = jax.nn.one_hot(axis, self.ndim, dtype=jnp.int32) * sign[:, None]
        new = agent.pos + step
        inside = jnp.all((new >= 0) & (new < self.Ngrid), axis=-1)
        new = jnp.where(inside[:, None], new, agent.pos)
        reached = jnp.all(new == agent.source, axis=-1)
        hits = self._draw_hits(key, params.hit_table, new, agent.source)
        back = jnp.all(agent.prev == new, axis=-1)  # where it was two steps before
        repeats = jnp.where(back, agent.repeats + 1, 0)
        stuck = (params.stuck_limit > 0) & (repeats > params.stuck_limit)
        hits = jnp.where(reached, FOUND, jnp.where(stuck, STOPPED, hits))
        moved = TrackingAgent(new, hits, agent.source, agent.pos, repeats)
        return moved, jnp.full(actions.shape, -1.0, jnp.float32), reached, stuck & ~reached

    def _obs(self, agent: TrackingAgent, params):
        pad = jnp.zeros((agent.pos.shape[0], 3 - self.ndim), jnp.float32)
        return jnp.concatenate([agent.pos.astype(jnp.float32), pad,
                                agent.hit[:, None].astype(jnp.float32)], axis=-1)
