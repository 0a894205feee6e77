"""Infotaxis and space-aware infotaxis in OTTO's source-tracking world
(:mod:`mbmarl.envs.source_tracking`), with the belief OTTO's heuristics hold.

**Belief.** Each agent keeps the posterior over the source's cell under the world's own hit
model (the searcher knows the physics, as in Vergassola et al. 2007 and OTTO): it starts
uniform, and every observation (position x, hits h) multiplies it by P(h | source, x), with
the cell x itself ruled out (the agent is there and has not found the source); each step's
hits are a new draw, so a cell visited again brings new evidence.

**Teammates over the lossy link** (ours: OTTO's world has one agent). Every step each agent
sends its record (cell, hits) to every other; each directed message is lost with probability
p (:func:`mbmarl.core.comm.arrivals`). A receiver multiplies its belief by the likelihood of
its own and of every arrived record, in sender order, then normalizes (:func:`fuse`); a lost
record only withholds evidence. A record of ``FOUND`` hits (the sender is on the source) puts
the whole belief on the sender's cell; one of ``STOPPED`` (it ended stuck) says nothing. One
agent, or p = 1: each belief holds its own hits only, as before.

**Decision** (OTTO's ``heuristicpolicy.py``, written here in JAX). For every move a landing on
y: p_end = b(y) (the source is found there), b' the belief without y, and for each hit value
h its probability P(h) = sum b' P(h | ., y) and posterior b'_h.
- infotaxis minimizes (1 - p_end) sum_h P(h) H(b'_h), the expected entropy in bits
  (a found source leaves 0);
- space-aware infotaxis (Loisy & Eloy 2022) minimizes (1 - p_end) sum_h P(h) v_h with
  v = log2(D + 2^(H - 1) - 1/2) where that is positive (else v itself), D the mean Manhattan
  distance from y under b'_h.
A move off the grid is never taken; a move whose p_end is 1 is taken at once. Ties go to the
first action within 1e-10 of the best, as OTTO breaks them, or within ``tie_tolerance`` of it
relatively (float32 rounding: OTTO computes in float64). Once the belief has settled on a cell
the agent is not next to, every score is below 1e-10 and this rule walks along -x: it is
OTTO's, and it moves the mean arrival time (results/otto-world).

**OTTO's evaluation protocol** (:func:`bayes_episodes`, ``evaluate.py``): no source is drawn;
each step's hits are drawn from the belief's own prediction, the probability of having found
the source accumulates, and an episode's arrival time is its expectation, sum over t of
P(not found before t); an episode runs until P(not found) < ``stop_p`` (1e-6), and fails at
``max_steps`` or stuck. The world itself (:class:`SourceTrackingEnv`) draws the source: its
mean arrival time estimates the same number, with more variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos import registry
from mbmarl.algos.registry import Algorithm
from mbmarl.core.comm import arrivals
from mbmarl.core.rollout import Controller
from mbmarl.envs.source_tracking import FOUND
from mbmarl.support.errors import InputError, require

EPS = 1e-10  # OTTO's EPSILON: a probability this small is zero


@dataclass(frozen=True)
class TrackingInfotaxisConfig:
    space_aware: bool = False  # False: infotaxis (OTTO's policy 0); True: policy 1
    tie_tolerance: float = 2e-6  # relative: moves scored within it of the best are ties

    def validate(self):
        if not isinstance(self.space_aware, bool):
            raise InputError(f"{registry.TRACKING_INFOTAXIS}: space_aware must be true or "
                              f"false, got {self.space_aware!r}")
        tol = self.tie_tolerance
        require({"tie_tolerance": isinstance(tol, int | float) and math.isfinite(tol)
                 and 0 <= tol < 1}, registry.TRACKING_INFOTAXIS, obj=self)


class Model(NamedTuple):
    env: object  # the SourceTrackingEnv (static facts: Ngrid, ndim, likelihood windows)
    table: jax.Array  # [Nhits, (2N-1)^ndim] P(h | source offset)
    manhattan: jax.Array  # [(2N-1)^ndim] Manhattan length of each offset
    space_aware: bool
    tie_tolerance: float


def build_model(env, cfg: TrackingInfotaxisConfig | None = None, table=None) -> Model:
    cfg = cfg or TrackingInfotaxisConfig()
    cfg.validate()
    if not hasattr(env, "Ngrid"):
        raise InputError(f"{registry.TRACKING_INFOTAXIS} searches OTTO's source-tracking "
                          "worlds only (--env source-tracking, -1d, -3d)")
    ax = np.abs(np.arange(-(env.Ngrid - 1), env.Ngrid))
    man = sum(np.meshgrid(*([ax] * env.ndim), indexing="ij"))
    table = env.default_params().hit_table if table is None else table
    return Model(env, table, jnp.asarray(man, jnp.float32), bool(cfg.space_aware),
                 float(cfg.tie_tolerance))


def _axes(m: Model):
    return tuple(range(-m.env.ndim, 0))


def entropy_bits(p, axes):
    """OTTO's entropy, -sum p log2 p over the cells where p > 1e-10, of a normalized ``p``;
    the largest cell's term from the mass of the others (its own value, 1 - that mass, has
    too few digits in float32 once the belief has nearly settled on it)."""
    flat = p.reshape(p.shape[: p.ndim - len(axes)] + (-1,))
    top = jnp.argmax(flat, axis=-1)
    is_top = jnp.arange(flat.shape[-1]) == top[..., None]
    others = jnp.where(is_top, 0.0, flat)
    safe = jnp.where(others > EPS, others, 1.0)
    h = -(jnp.where(others > EPS, others * jnp.log2(safe), 0.0)).sum(-1)
    eps = jnp.clip(others.sum(-1), 0.0, 0.5)
    v = flat.max(-1)
    settled = -(1.0 - eps) * jnp.log1p(-eps) / math.log(2)  # v = 1 - eps > 1/2
    spread = jnp.where(v > EPS, -v * jnp.log2(jnp.where(v > EPS, v, 1.0)), 0.0)
    return h + jnp.where(v > 0.5, settled, spread)


def _normalize(b, axes):
    z = b.sum(axes, keepdims=True)
    return jnp.where(z > EPS, b / jnp.where(z > EPS, z, 1.0), b)


def initial_belief(m: Model):
    n = m.env.Ngrid
    return jnp.full((n,) * m.env.ndim, 1.0 / n**m.env.ndim, jnp.float32)


def update(m: Model, b, x, h):
    """The belief after ``h`` hits at ``x [ndim]`` (the cell x ruled out)."""
    lik = m.env.likelihood(m.table, x)[h]  # 0 at x
    return _normalize(b * lik, _axes(m))


def fuse(m: Model, b, x, h, arrived):
    """One receiver's belief ``b`` after the step's records ``x [n, ndim]``, ``h [n]`` where
    ``arrived [n]`` (its own among them): each multiplies it by P(h | source, x) in sender
    order, then one normalization; the first arrived ``FOUND`` record's cell takes all the
    mass. With the agent's own record alone it is :func:`update`."""

    def one(b, rec):
        xj, hj, use = rec
        lik = m.env.likelihood(m.table, xj)[jnp.maximum(hj, 0)]
        return jnp.where(use & (hj >= 0), b * lik, b), None

    b, _ = jax.lax.scan(one, b, (x, h, arrived))
    found = arrived & (h == FOUND)
    at = x[jnp.argmax(found)]
    point = jnp.zeros_like(b).at[tuple(at[i] for i in range(m.env.ndim))].set(1.0)
    return jnp.where(found.any(), point, _normalize(b, _axes(m)))


def _landing(m: Model, x):
    """``[A, ndim]`` where each move lands and ``[A]`` whether it stays on the grid."""
    a = jnp.arange(m.env.num_actions)
    step = jax.nn.one_hot(a // 2, m.env.ndim, dtype=jnp.int32) * (2 * (a % 2) - 1)[:, None]
    y = x[None] + step
    return y, jnp.all((y >= 0) & (y < m.env.Ngrid), axis=-1)


def after_move(m: Model, b, y):
    """For a move onto ``y``: ``(p_end, 1 - p_end, P(h) [Nhits], posteriors [Nhits, N...])``;
    1 - p_end is summed from the other cells (it has more digits than 1 minus p_end)."""
    axes = _axes(m)
    idx = tuple(y[i] for i in range(m.env.ndim))
    p_end = b[idx]
    rest = b.at[idx].set(0.0)
    total = b.sum()
    p_miss = jnp.where(total > EPS, rest.sum() / jnp.where(total > EPS, total, 1.0), 0.0)
    rest = _normalize(rest, axes)
    post = rest[None] * m.env.likelihood(m.table, y)
    p_hit = post.sum(axes)
    scale = jnp.where(p_hit > EPS, p_hit, 1.0).reshape((-1,) + (1,) * m.env.ndim)
    return p_end, p_miss, p_hit, post / scale


def move_scores(m: Model, b, x):
    """``[A]`` the objective of each move (inf off the grid); the move is its argmin."""
    ys, ok = _landing(m, x)

    def score(y):
        p_end, p_miss, p_hit, post = after_move(m, b, y)
        h = entropy_bits(post, _axes(m))  # [Nhits]
        if m.space_aware:
            n = m.env.Ngrid
            start = tuple(n - 1 - y[i] for i in range(m.env.ndim))
            dist = jax.lax.dynamic_slice(m.manhattan, start, (n,) * m.env.ndim)
            d = (post * dist[None]).sum(_axes(m))
            v = d + 0.5 * jnp.expm1(h * math.log(2))  # D + 2^(H - 1) - 1/2
            val = jnp.where(v > 0, jnp.log2(jnp.maximum(v, 1e-30)), v)
        else:
            val = h
        val = p_miss * (jnp.where(p_hit > EPS, p_hit, 0.0) * val).sum()
        return jnp.where(p_miss < EPS, -EPS, val)  # the source is surely there

    vals = jax.vmap(score)(jnp.clip(ys, 0, m.env.Ngrid - 1))
    return jnp.where(ok, vals, jnp.inf)


def choose(m: Model, b, x):
    """The first move within the tie tolerance of the best (OTTO's rule: within 1e-10, which
    makes every move a tie once the belief has settled and every score is below it)."""
    vals = move_scores(m, b, x)
    best = vals.min()
    return jnp.argmax(vals - best < jnp.maximum(EPS, m.tie_tolerance * jnp.abs(best)))


def _cells(obs, m: Model):
    return jnp.round(obs[:, : m.env.ndim]).astype(jnp.int32), obs[:, 3].astype(jnp.int32)


class TrackState(NamedTuple):
    belief: jax.Array  # [n, N, ..., N] each agent's posterior over the source's cell


def fused_beliefs(m: Model, key, beliefs, obs, p):
    """``[n, N...]`` every agent's belief after the step's records that reach it (each
    directed message lost with probability ``p``, drawn from ``key``), the agents' cells, and
    ``[n]`` whether a record of at least one hit (or of the source found) and whether one of the
    source found reached each."""
    x, h = _cells(obs, m)
    arrived = arrivals(key, obs.shape[0], p)  # [receiver, sender]
    hit = (arrived & ((h >= 1) | (h == FOUND))[None]).any(1)
    found = (arrived & (h == FOUND)[None]).any(1)
    return jax.vmap(lambda b, row: fuse(m, b, x, h, row))(beliefs, arrived), x, hit, found


def tracking_controller(m: Model, p=1.0) -> Controller:
    """Each agent fuses its own and the arrived records (``p``: the link's message loss), then
    takes its move."""

    def init(key, obs):
        return TrackState(jnp.broadcast_to(initial_belief(m), (obs.shape[0],)
                                           + (m.env.Ngrid,) * m.env.ndim))

    def act(key, s: TrackState, obs):
        b, x, _, _ = fused_beliefs(m, key, s.belief, obs, p)
        acts = jax.vmap(lambda b, x: choose(m, b, x))(b, x)
        return acts.astype(jnp.int32), TrackState(b)

    return Controller(init, act)


class BayesResult(NamedTuple):
    arrival: jax.Array  # [E] expected arrival time, sum_t P(not found before t)
    weighted: jax.Array  # [E] sum_t t P(found at t): OTTO's pooled mean is sum / sum found
    p_not_found: jax.Array  # [E] at the end
    failed: jax.Array  # [E] stopped at max_steps or stuck (OTTO's failures)
    steps: jax.Array  # [E] steps run
    initial_hit: jax.Array  # [E]


def bayes_episode(m: Model, key, p_init, max_steps: int, stop_p: float = 1e-6,
                  stuck_limit: int = 8, decide=None):
    """One episode of OTTO's ``evaluate.py`` protocol (no source drawn; hits from the belief);
    ``decide(belief, x) -> move`` is the searcher (default: this model's heuristic)."""
    decide = (lambda b, x: choose(m, b, x)) if decide is None else decide
    n, nd = m.env.Ngrid, m.env.ndim
    k0, key = jax.random.split(key)
    start = jnp.full((nd,), n // 2, jnp.int32)
    h0 = jax.random.categorical(k0, jnp.log(p_init)).astype(jnp.int32)
    b = update(m, initial_belief(m), start, h0)
    far = jnp.full((nd,), -1, jnp.int32)
    z = jnp.zeros((), jnp.float32)
    # t, key, belief, x, prev, repeats, p_not_found, arrival, weighted, stop (0 on, 1 ok, 2 fail)
    c0 = (jnp.zeros((), jnp.int32), key, b, start, far, jnp.zeros((), jnp.int32),
          jnp.ones((), jnp.float32), z, z, jnp.zeros((), jnp.int32))

    def body(c):
        t, key, b, x, prev, rep, pnf, arr, wsum, _ = c
        key, k_hit = jax.random.split(key)
        a = decide(b, x)
        ys, ok = _landing(m, x)
        y = jnp.where(ok[a], ys[a], x)
        p_end, p_miss, p_hit, post = after_move(m, b, y)
        h = jax.random.categorical(k_hit, jnp.log(jnp.maximum(p_hit, 0.0))).astype(jnp.int32)
        t = t + 1
        arr, wsum = arr + pnf, wsum + t * pnf * p_end
        pnf = pnf * p_miss
        rest_empty = p_miss <= EPS  # the belief held nothing but y
        b = post[h]
        rep = jnp.where(jnp.all(prev == y), rep + 1, 0)
        found = (pnf < stop_p) | rest_empty
        fail = (t >= max_steps) | ((stuck_limit > 0) & (rep > stuck_limit))
        stop = jnp.where(found, 1, jnp.where(fail, 2, 0))
        return t, key, b, y, x, rep, pnf, arr, wsum, stop

    t, _, _, _, _, _, pnf, arr, wsum, stop = jax.lax.while_loop(lambda c: c[-1] == 0, body, c0)
    return BayesResult(arr, wsum, pnf, stop == 2, t, h0)


def bayes_episodes(env, cfg: TrackingInfotaxisConfig | None, key, episodes: int,
                   batch: int = 1, stop_p: float = 1e-6) -> BayesResult:
    """``episodes`` of OTTO's protocol in one compiled program: batches of ``batch`` vmapped
    episodes, one batch after another (a batch runs as long as its slowest episode; on this
    CPU one at a time was the fastest, 1024 episodes in 35 s against 142 s in batches of 64)."""
    m = build_model(env, cfg)
    p = env.default_params()
    batch = max(1, min(batch, episodes))
    chunks = -(-episodes // batch)
    keys = jax.random.split(key, chunks * batch).reshape(chunks, batch, -1)

    @jax.jit
    def run(keys, table, p_init):
        mm = m._replace(table=table)
        one = jax.vmap(lambda k: bayes_episode(mm, k, p_init, env.max_steps, stop_p,
                                               env.stuck_limit))
        return jax.lax.map(one, keys)

    out = run(keys, p.hit_table, p.initial_hit)
    return jax.tree_util.tree_map(lambda v: v.reshape(-1)[:episodes], out)


def memory_bytes(env, cfg, trials: int) -> float:
    """The belief and one step's planning arrays (moves x hit values x cells) per agent; the
    trials run one after another (``sequential``), so one trial's worth at a time."""
    cells = env.Ngrid**env.ndim
    return float(env.num_agents) * cells * 4 * (2 + 3 * env.num_actions * env.Nhits)


def _label(cfg) -> str:
    return "space-aware infotaxis" if cfg is not None and cfg.space_aware else "infotaxis"


ALGORITHMS = [
    Algorithm(
        name=registry.TRACKING_INFOTAXIS,
        summary="infotaxis (space_aware: space-aware infotaxis) on the exact belief of OTTO's "
                "source-tracking world",
        config=TrackingInfotaxisConfig,
        needs=frozenset({"hits", "comm"}),
        default=False,
        memory=memory_bytes,
        sequential=True,  # measured: 640 trials one after another 4x faster than vmapped
        bundle="planner",  # mbmarl.deploy.tracking_runtime flies it in numpy
        label=_label,
        controller=lambda params, inputs, cfg, env: tracking_controller(build_model(env, cfg),
                                                                        inputs.loss()),
    ),
]
