"""Infotaxis (Vergassola, Villermaux & Shraiman, Nature 2007), single and cooperative over the
paper's lossy link, on a belief that infers the plume with its source: the model-based
searcher of the field's state of the art, honest about what a user knows.

**Belief.** Each agent keeps a joint distribution over the source cell and K hypotheses of
the plume's physics (:mod:`mbmarl.algos.plume_belief`: current, heading, diffusivity,
release, threshold), on a grid of candidate cells covering the field's box
(``belief_spacing`` in metres, or ``belief_coarsening`` field spacings; coarser is faster,
about 8x per doubling in 3D, at the price of a source between cells; a flat axis has one
cell). It starts uniform and is updated by Bayes after every reading, in log space, with a
likelihood that survives a wrong model (an outlier mixture; the module above says why). Not
having found the source is evidence too: the cells within the detection range of the agent's
own position are ruled out under every hypothesis. What the searcher knows (``model``, the
prior box, the knobs a user gives, the oracles) is :mod:`mbmarl.algos.infotaxis_config`.

**Decision.** Each step every agent takes the move that minimizes the expected entropy of the
*source* (the joint belief marginalized over the hypotheses: learning the plume is worth only
what it says about the source), the probability of finding the source by that move included,
after which the entropy is 0. A move is planned on the ``plan_hypotheses`` (M) hypotheses of
most posterior mass, renormalized (8 of 125 by default: planning costs M / K, and after a few
readings the others hold almost nothing); the belief keeps all K. The outcomes of the next
reading are a 0 and ``bins`` bins of log concentration between the lowest threshold and 0 (the
update itself uses the exact reading). ``space_aware = true``: the space-aware infotaxis of
Loisy & Eloy (2022), minimizing the expectation of ``log2(D + 2^(H - 1) + aware_offset)`` with
H the source's entropy in bits and D its mean distance to the agent in moves (``distance =
moves``: on the graph of where the environment's moves land, :mod:`mbmarl.algos.reach`, which
on an irregular point cloud is not the Manhattan count; ``manhattan``: metres / step, Loisy &
Eloy's grid distance). It is the default (ours): in the science study's oracle cells it beat
plain infotaxis on both generated fields (docs/results.md); results/unknown-plume compares the
two with the plume inferred. ``aware_offset`` is -1/2, as in their formula and OTTO's
``heuristicpolicy.py``: the term then equals D exactly when the belief is one cell (H = 0), the
steps a searcher that knows the source still needs; our earlier +1/2 added one phantom step to
every outcome (it is kept as an option; results/unknown-plume compares the two).

**Cooperation over the lossy link.** Every step each agent sends its raw record (position,
reading) to every other agent; each directed message is lost with probability p
(:mod:`mbmarl.core.comm`'s model). A received record is fused like the receiver's own; Bayes'
update commutes, so a lost record only withholds information. Each field point's reading is
fused once per receiver: the fields are static, the same place gives the same reading, and
fusing it again (A, B, A, or two agents on one point) would over-sharpen the belief.
p = 1: independent searchers; p = 0: every agent fuses every reading. The "not found here"
evidence is each agent's own: a message does not say whether its sender has just found the
source.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from mbmarl.algos import misfit as mf
from mbmarl.algos import plume_belief as pb
from mbmarl.algos import plume_marginal as pm
from mbmarl.algos import registry
from mbmarl.algos.infotaxis_config import (  # noqa: F401 (the searcher's settings, here too)
    DEFAULT_KNOBS,
    InfotaxisConfig,
    _say_defaults,
    is_marginal,
    physics,
)
from mbmarl.algos.reach import moves_to_cells
from mbmarl.algos.registry import Algorithm
from mbmarl.core.comm import arrivals
from mbmarl.core.rollout import Controller
from mbmarl.envs.plume import land, snap
from mbmarl.support.errors import InputError

MAX_CELLS = 2_000_000
NEG = -1e30  # log of a probability that is zero (finite, so that sums stay finite)


class Model(NamedTuple):
    plume: pb.Plume
    aware_offset: jax.Array
    reach: jax.Array | None  # [field points, C] uint8 moves to each cell; None: Manhattan
    plan: int  # M hypotheses a move is planned on (static)
    marginal: bool  # the release integrated out (plume_marginal's belief; static)
    bins: int  # planning bins of a detection (static)
    stay: bool  # the environment's wall rule: a move out of the box stays (static)
    env_params: object  # the environment's params: where moves land, the detection range
    cast: str = "infotaxis"  # until a detection (InfotaxisConfig.before_detection; static)
    misfit: mf.Misfit | None = None  # where the model fits badly: gradient ascent (on_misfit)

    @property
    def cells(self):
        return self.plume.cells


def cells_along(e, spacing: float) -> int:
    """Cells of the belief along an axis of extent ``e`` (capped: a tiny spacing on a wide
    box overflows a float's conversion; any count near the cap is refused anyway)."""
    return int(round(min(float(e) / spacing, 1e15))) + 1 if e > 0 else 1


def cell_count(extent, spacing: float) -> int:
    """Cells of a grid of ``spacing`` over a box of ``extent``, counted in Python integers
    without building its axes (an int64 product can wrap round)."""
    return math.prod(cells_along(e, spacing) for e in extent)


def cell_axes(extent, spacing: float) -> list[np.ndarray]:
    return [np.linspace(0.0, e, cells_along(e, spacing)) if e > 0 else np.zeros(1)
            for e in extent]


def _spacing(fld, cfg: InfotaxisConfig) -> float:
    return cfg.belief_spacing or cfg.belief_coarsening * fld.spacing


def belief_size(fld, cfg: InfotaxisConfig) -> tuple[int, int]:
    """``(hypotheses, cells)`` of one agent's belief, counted without building its axes and
    in Python integers (a tiny spacing on a wide box would allocate axes of billions of
    cells, and their product wraps round in int64)."""
    return cfg.count(), cell_count(fld.extent, _spacing(fld, cfg))


def build_model(env, cfg: InfotaxisConfig | None = None) -> Model:
    cfg = cfg or InfotaxisConfig()
    cfg.validate()
    fld = env.field
    k, count = belief_size(fld, cfg)
    if k * count > MAX_CELLS:
        raise InputError(f"infotaxis: a belief of {k:,} hypotheses x {count:,} cells at "
                          f"spacing {_spacing(fld, cfg):g} is too large (limit {MAX_CELLS:,}); "
                          "raise infotaxis.belief_coarsening or lower infotaxis.hypotheses")
    axes = cell_axes(fld.extent, _spacing(fld, cfg))
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), 0).reshape(3, -1)
    p = env.default_params()
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    reach = (jnp.asarray(moves_to_cells(env, cells))
             if cfg.space_aware and cfg.distance == "moves" else None)
    # p's arrays may be traced (a controller is built inside the compiled evaluation)
    phys = physics(fld, cfg)
    # a threshold in the sensor's units: the bins reach the highest release, not 1
    top = float(np.log(phys.release).max()) if cfg.marginal() and cfg.threshold else 0.0
    return Model(pb.plume(cells, 0.5 * fld.spacing, phys, cfg.sigma, cfg.outlier, cfg.bins,
                          top),
                 f32(cfg.aware_offset), reach, min(cfg.plan_hypotheses or k, k),
                 is_marginal(cfg), int(cfg.bins), env.wall == "stay", p,
                 cfg.before_detection,
                 mf.Misfit(float(cfg.misfit_below), int(cfg.misfit_after))
                 if cfg.on_misfit == registry.GRADIENT else None)


def _near(m: Model, x):
    dx, dy, dz = pb.gap(m.plume, x)
    return dx * dx + dy * dy + dz * dz <= m.env_params.detection_range**2


def normalize(logb):
    """Over every axis (hypotheses x cells)."""
    return logb - logsumexp(logb)


def source_belief(logb):
    """``[C]`` log of the source's marginal: the joint ``[K, C]`` summed over hypotheses."""
    return logsumexp(logb, axis=-2)


def final_belief(env, cfg, controller_state):
    """The first trial's first agent's source belief at the end of its episode, from a
    recorded run's controller states: ``(cell centres [C, 3] in field coordinates, the
    probability of each)``."""
    import numpy as np

    cells = np.asarray(build_model(env, cfg).cells).T + env.field.lower
    b = np.exp(np.asarray(source_belief(controller_state.logb[0, 0])).astype(np.float64))
    return cells, b / b.sum()


def rule_out(m: Model, logb, x):
    """Not found from ``x``: the cells within the detection range have probability 0.
    ``(normalized logb, [K] log posterior mass of each hypothesis)``: one pass of ``exp`` over
    the belief gives both (planning picks its hypotheses by the masses)."""
    logb = jnp.where(_near(m, x)[None], NEG, logb)
    mass = logsumexp(logb, axis=-1)
    total = logsumexp(mass)
    return logb - total, mass - total


def _spread(weights):
    """Per row of ``weights [..., C]`` (unnormalized, >= 0): total mass Z and the entropy of
    weights / Z in nats."""
    z = weights.sum(-1)
    safe = jnp.maximum(z, 1e-30)
    s = (weights * jnp.log(jnp.maximum(weights, 1e-37))).sum(-1)
    return z, jnp.where(z > 0, jnp.log(safe) - s / safe, 0.0)


def _most_probable(m: Model, logb, stats=None, mass=None):
    """The M hypotheses of most posterior mass (``mass [K]``, their log masses, where known),
    their joint renormalized, and their release statistics (marginal belief): planning is
    M / K of the cost, and after a few readings the posterior leaves the rest with nothing
    (the belief itself keeps all K)."""
    if m.plan >= logb.shape[0]:
        return m.plume, logb, stats
    mass = logsumexp(logb, axis=-1) if mass is None else mass
    best, top = jax.lax.top_k(mass, m.plan)
    return (pb.hypotheses(m.plume, top), logb[top] - logsumexp(best),
            None if stats is None else pm.top(stats, top))


def choose_move(m: Model, key, logb, x, visited, space_aware: bool, stats=None, mass=None):
    """The action minimizing the expected entropy of the source (or the space-aware
    objective) after it. A move to a point whose reading the agent already has brings no new
    reading, only the not-found evidence there; exact ties are broken at random. The
    posterior of an outcome o is b(k, s) P(o | k, s) / Z_o; its source marginal sums over k."""
    # where each move lands, by the environment's rule (a move on an irregular cloud may land
    # back where it started, which brings nothing)
    at = snap(m.env_params, x)
    to, _ = land(m.env_params, at, jnp.arange(m.env_params.moves.shape[0]), m.stay)  # [A]
    targets = m.env_params.points[to]  # [A, 3]
    known = visited[to]
    plume, logb, stats = _most_probable(m, logb, stats, mass)
    b = jnp.exp(logb)  # [M, C]

    def score(xa, seen, to):
        rest = jnp.where(_near(m, xa)[None], 0.0, b)  # [M, C], unnormalized: not found
        po = (pb.outcome_probs(plume, xa) if stats is None
              else pm.outcome_probs(plume, stats, xa, m.bins))  # [O, M, C]
        post = (rest[None] * po).sum(1)  # [O, C] each outcome's source marginal, unnormalized
        weight, h = _spread(post)  # [O]: sums to 1 - P(found)
        marginal = rest.sum(0)
        w_seen, h_seen = _spread(marginal)
        if space_aware:
            if m.reach is None:
                dx, dy, dz = pb.gap(m.plume, xa)
                dist = (jnp.abs(dx) + jnp.abs(dy) + jnp.abs(dz)) / m.env_params.step_size
            else:
                dist = m.reach[to].astype(jnp.float32)

            def aware(w, z, h):  # log2(mean distance + 2^(H - 1) + offset), H in bits
                mean_d = (w * dist).sum(-1) / jnp.maximum(z, 1e-30)
                v = mean_d + 2.0 ** (h / math.log(2) - 1) + m.aware_offset
                return jnp.where(v > 0, jnp.log2(jnp.maximum(v, 1e-30)), v)

            val, val_seen = aware(post, weight, h), aware(marginal, w_seen, h_seen)
        else:
            val, val_seen = h, h_seen
        # finding the source leaves 0 (either objective)
        return jnp.where(seen, w_seen * val_seen, (weight * val).sum())

    vals = jax.vmap(score)(targets, known, to)
    return jnp.argmin(vals + 1e-6 * jax.random.uniform(key, vals.shape)).astype(jnp.int32)


class InfoState(NamedTuple):
    logb: jax.Array  # [n, K, C] each agent's joint belief over hypotheses and source cells
    visited: jax.Array  # [n, field points] where the agent has fused a reading (own or received)
    stats: pm.Stats | None = None  # [n, ...] the marginal belief's release statistics
    received: jax.Array | None = None  # [receiver, sender] the last step's arrivals (a replay)
    cast: tuple | None = None  # a cast (Model.cast): (heard [n], heading [n], last position)
    fit: pm.Fit | None = None  # [n] each agent's model fit (marginal belief)
    shadow: tuple | None = None  # gradient ascent's state beside it (Model.misfit)


def fresh_records(arrived, idx, visited):
    """``[receiver, sender]``: which arrived records bring a reading the receiver has not
    fused: a point it has no reading of, and the first sender on that point this step."""
    n = idx.shape[0]
    new = arrived & ~visited[jnp.arange(n)[:, None], idx[None, :]]
    earlier = (idx[:, None] == idx[None, :]) & (jnp.arange(n)[:, None] < jnp.arange(n)[None, :])
    # sender j is a duplicate for receiver r if an earlier sender i on j's point is fused by r
    dup = (new[:, :, None] & earlier[None]).any(1)
    return new & ~dup


def infotaxis_controller(m: Model, p, space_aware: bool = False) -> Controller:
    """Each agent fuses its own and the received readings, then takes its infotactic move."""

    def marginal_gain(s: InfoState, pos, y, use):
        """Each receiver fuses its records in one update (the release's statistics merged);
        the unit release's plume and a zero's increment at each sender are computed once."""
        mus = jax.vmap(lambda x: pb.log_mean_conc(m.plume, x))(pos)  # [sender, K, C]
        rec = pm.records(m.plume, mus, y)
        return (*pm.update_all(m.plume, s.stats, rec, use), rec)

    def fuse(key, s: InfoState, obs):
        n = obs.shape[0]
        pos, y = obs[:, :3], obs[:, 3]
        arrived = arrivals(key, n, p)
        idx = snap(m.env_params, pos)  # [sender]
        use = fresh_records(arrived, idx, s.visited)  # [receiver, sender]
        if m.marginal:
            gain, stats, rec = marginal_gain(s, pos, y, use)
        else:
            ll = jax.vmap(lambda x, v: pb.log_likelihood(m.plume, x, v))(pos, y)  # [s, K, C]
            gain, stats = jnp.einsum("rs,skc->rkc", use.astype(ll.dtype), ll), None
        joint = s.logb + gain
        logb, mass = jax.vmap(lambda lb, x: rule_out(m, lb, x))(joint, pos)
        visited = s.visited.at[jnp.arange(n)[:, None], idx[None, :]].max(use)
        cast = s.cast
        if cast is not None:  # an agent has heard once it fused a reading above 0
            cast = (cast[0] | (use & (y > 0)[None, :]).any(1), *cast[1:])
        fit = s.fit
        if fit is not None:  # the log predictive of the records under the belief, per agent
            fit = pm.fit_update(m.plume, fit, rec, use, jax.vmap(logsumexp)(joint))
        return InfoState(logb, visited, stats, arrived, cast, fit, s.shadow), mass

    def init(key, obs):
        n = obs.shape[0]
        k, c = m.plume.log_q.shape[0], m.cells.shape[1]
        logb = jnp.full((n, k, c), -jnp.log(k * c), jnp.float32)
        stats = (jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n, *a.shape)),
                                        pm.empty(k, c)) if m.marginal else None)
        cast = ((jnp.zeros(n, bool), jnp.zeros(n, jnp.int32), jnp.full((n, 3), jnp.inf))
                if m.cast != "infotaxis" else None)
        shadow = (mf.init(m.env_params.moves.shape[0], key, obs) if m.misfit is not None
                  else None)
        return InfoState(logb, jnp.zeros((n, m.env_params.points.shape[0]), bool), stats,
                         jnp.ones((n, n), bool), cast, pm.fit_empty(n) if m.marginal else None,
                         shadow)

    def act(key, s: InfoState, obs):
        k_link, k_tie = jax.random.split(key)
        s, mass = fuse(k_link, s, obs)
        keys = jax.random.split(k_tie, obs.shape[0])
        acts = jax.vmap(lambda k, lb, x, v, st, w: choose_move(m, k, lb, x, v, space_aware, st,
                                                               w))(
            keys, s.logb, obs[:, :3], s.visited, s.stats, mass)
        if s.cast is not None:
            heard, heading, last = s.cast
            # a new heading at the start and wherever the last move did not move the agent
            blocked = jnp.all(obs[:, :3] == last, axis=-1) | ~jnp.isfinite(last).all(-1)
            turn = jax.random.randint(jax.random.fold_in(k_tie, 1), heading.shape, 0,
                                      m.env_params.moves.shape[0])
            heading = jnp.where(blocked, turn, heading).astype(jnp.int32)
            cast = ~heard
            if m.cast == "idle-cast":  # only where the infotactic move brings no new reading
                at = snap(m.env_params, obs[:, :3])
                to, _ = land(m.env_params, at, acts, m.stay)
                cast &= s.visited[jnp.arange(acts.shape[0]), to]
            acts = jnp.where(cast, heading, acts)
            s = s._replace(cast=(heard, heading, obs[:, :3]))
        if s.shadow is not None:
            acts, shadow = mf.fall_back(m.misfit, m.env_params.moves.shape[0],
                                        jax.random.fold_in(k_tie, 2), s.fit, s.shadow, obs, acts)
            s = s._replace(shadow=shadow)
        return acts, s

    def view(s: InfoState):  # a replay: the first agent's belief over the source cells, the link
        return {"belief": jnp.exp(source_belief(s.logb[0])), "received": s.received}

    report = (lambda s: {"model_fit": pm.fit_per_reading(s.fit)}) if m.marginal else None
    return Controller(init, act, view, report)


def memory_bytes(env, cfg: InfotaxisConfig | None, trials: int) -> float:
    """Episodes vmapped over trials: beliefs and the planning arrays per agent and trial."""
    cfg = cfg or InfotaxisConfig()
    k, cells = belief_size(env.field, cfg)
    points = env.field.points.shape[0]
    plan = min(cfg.plan_hypotheses or k, k)
    stats = 3 * k if is_marginal(cfg) else 0  # the release's statistics
    per_agent = cells * 4 * (3 * k + stats + plan * env.num_actions * (2 * cfg.bins + 8)) + points
    shared = points * cells if cfg.space_aware and cfg.distance == "moves" else 0
    return float(trials) * env.num_agents * per_agent + shared


def _label(cfg) -> str:
    name = "space-aware infotaxis" if cfg.space_aware else "infotaxis"
    if cfg.on_misfit != registry.INFOTAXIS:  # a table must not name the fallback as the searcher
        name += f", {cfg.on_misfit} on misfit"
    oracle = {"known": "the generator's knobs", "fitted": "the model fitted to the whole field"}
    return f"{name} (oracle: {oracle[cfg.model]})" if cfg.model in oracle else name


ALGORITHMS = [
    Algorithm(
        name=registry.INFOTAXIS,
        bundle="planner",  # mbmarl.deploy.infotaxis_runtime flies it in numpy
        summary="infotaxis on a belief over the source and the plume's physics, readings "
                "shared over the lossy link",
        config=InfotaxisConfig,
        needs=frozenset({"concentration", "one-field", "comm"}),
        default=False,  # a belief per agent: minutes per 100 trials on the default field
        memory=memory_bytes,
        sequential=True,  # its trials end when they end (a batch waits for its slowest)
        label=_label,
        controller=lambda params, inputs, cfg, env: infotaxis_controller(
            build_model(env, cfg), inputs.loss(),
            bool(cfg.space_aware) if cfg else False),
    ),
]
