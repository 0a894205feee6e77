"""Infotaxis (Vergassola, Villermaux & Shraiman, Nature 2007), single and cooperative over the
paper's lossy link: the model-based searcher of the field's state of the art.

**Belief.** Each agent keeps a distribution over the source position on a grid of candidate
cells covering the field's box (``belief_spacing`` in metres, or ``belief_coarsening`` field
spacings, default one, on which the steady field's model is exact; coarser is faster, about
8x per doubling in 3D, at the price of a source between cells; a flat axis has one cell).
It starts uniform and is updated by Bayes after every reading, in log space.

**Observation model** (what the searcher may know: the current, the turbulent diffusivity and
the sensor threshold, never the source). The mean plume of a point source at s in a uniform
current U along heading theta with diffusivity D (steady advection-diffusion),
``c(x | s) = exp(-U (r - d.u) / 2D) / r`` with d = x - s, r = max(|d|, spacing / 2), scaled by
r_min so that its maximum is 1, like the fields (normalized to their maximum). A reading y is
the concentration the sensor reports: a positive value above the threshold tau or 0 below it.
We use the value, not only detection or non-detection, because the magnitude is informative and
our fields report it: log y ~ Normal(log c(x | s), sigma) (turbulent concentrations are roughly
log-normal; sigma absorbs the model's error), and a 0 has the censored probability
P(log y < log tau). Not having found the source is evidence too: the cells within the
detection range of the agent's own position are ruled out.

**Decision.** Each step every agent takes the move that minimizes the expected entropy of its
belief after the move (the probability of finding the source by that move included, after
which the entropy is 0); the outcomes of the next reading are the below-threshold outcome and
``bins`` bins of log concentration between log tau and 0 (the update itself uses the exact
reading). ``space_aware = true``: the space-aware infotaxis of Loisy & Eloy (2022) as we read
it, minimizing the expectation of ``log2(D + 2^(H - 1) + 1/2)`` with H the entropy in bits and
D the belief's mean distance to the agent in steps (0 once the source is found).

**Cooperation over the lossy link.** Every step each agent sends its position and reading to
every other agent; each directed message is lost with probability p (:mod:`mbmarl.comm`'s
model). A received reading is fused into the receiver's belief exactly like its own; a lost one
is never seen. A reading is fused once per new position of its sender (the fields are static:
a reading repeated at the same place says nothing new). p = 1: independent searchers; p = 0:
every agent fuses every reading. The "not found here" evidence is each agent's own: a message
does not say whether its sender has just found the source.

**Knobs.** From the field's generator (:class:`mbmarl.fields.synth.PlumeConfig`: the depth-mean
current, its heading, diffusivity = puff growth + turbulence, its threshold; the steady field's
current and diffusivity); a field without them (a user's CSV) uses the defaults below and says
so on stderr; any knob can be set in ``[infotaxis]``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jax.scipy.stats import norm

from mbmarl.algos import registry
from mbmarl.algos.registry import Algorithm
from mbmarl.envs.plume import snap
from mbmarl.errors import MbmarlError, require
from mbmarl.rollout import Controller

DEFAULT_KNOBS = {"current": 0.1, "heading": 0.0, "diffusivity": 1.0, "threshold": 1e-3}
MAX_CELLS = 2_000_000
NEG = -1e30  # log of a probability that is zero (finite, so that sums stay finite)


@dataclass(frozen=True)
class InfotaxisConfig:
    belief_spacing: float | None = None  # metres; default: belief_coarsening x field spacing
    belief_coarsening: float = 1.0  # belief cell in field spacings, where no belief_spacing
    sigma: float = 1.0  # spread of log concentration around the model
    bins: int = 4  # outcome bins of a reading above the threshold, for planning
    space_aware: bool = False
    current: float | None = None  # m/s; None: from the field's generator, else the default
    heading: float | None = None  # radians, 0 = +x
    diffusivity: float | None = None  # m^2/s
    threshold: float | None = None  # relative to the field's maximum

    def validate(self):
        def ok(v, cond):
            return v is None or (math.isfinite(v) and cond(v))

        require({
            "belief_spacing": ok(self.belief_spacing, lambda v: v > 0),
            "belief_coarsening": ok(self.belief_coarsening, lambda v: v > 0),
            "sigma": math.isfinite(self.sigma) and self.sigma > 0,
            "bins": self.bins >= 1,
            "current": ok(self.current, lambda v: v >= 0),
            "heading": ok(self.heading, lambda v: True),
            "diffusivity": ok(self.diffusivity, lambda v: v > 0),
            "threshold": ok(self.threshold, lambda v: 0 < v < 1),
        }, registry.INFOTAXIS, obj=self)


def field_knobs(fld) -> tuple[dict, bool]:
    """``(knobs, from_field)``: the physics the searcher may know about ``fld``."""
    meta = fld.meta or {}
    cfg = meta.get("config") if meta.get("generator") == "puff-plume" else None
    if cfg:
        return {"current": cfg["current"] * (1 + cfg["shear_bottom"]) / 2,
                "heading": cfg["current_heading"],
                "diffusivity": cfg["diffusivity"] + cfg["turbulence"],
                "threshold": cfg["threshold"]}, True
    if meta.get("generator") == "steady-advection-diffusion" and "diffusivity" in meta:
        return {"current": meta["current"], "heading": 0.0, "diffusivity": meta["diffusivity"],
                "threshold": DEFAULT_KNOBS["threshold"]}, True
    return dict(DEFAULT_KNOBS), False


@lru_cache(maxsize=32)
def _say_defaults(name: str) -> None:
    print(f"infotaxis: field {name!r} has no plume knobs; using the defaults "
          + ", ".join(f"{k} {v}" for k, v in DEFAULT_KNOBS.items()), file=sys.stderr)


class Model(NamedTuple):
    # cells are stored by axis ([3, C], not [C, 3]): XLA on a CPU vectorizes one long axis, and
    # a reduction over a trailing axis of 3 made every belief operation ~40x slower
    cells: jax.Array  # [3, C] candidate source positions (the box's relative coordinates)
    moves: jax.Array  # [A, 3] displacement of each action
    upper: jax.Array  # [3]
    detect: jax.Array  # detection range
    step: jax.Array
    r_min: jax.Array
    wind: jax.Array  # [3] unit vector of the current
    current: jax.Array
    diffusivity: jax.Array
    log_tau: jax.Array
    sigma: jax.Array
    edges: jax.Array  # [bins + 1] log-concentration bin edges from log tau up
    env_params: object  # the environment's params: positions snap to field points like moves


def cell_axes(extent, spacing: float) -> list[np.ndarray]:
    return [np.linspace(0.0, e, max(1, int(round(e / spacing)) + 1)) if e > 0 else np.zeros(1)
            for e in extent]


def build_model(env, cfg: InfotaxisConfig | None = None) -> Model:
    cfg = cfg or InfotaxisConfig()
    cfg.validate()
    fld = env.field
    knobs, known = field_knobs(fld)
    given = {k: getattr(cfg, k) for k in DEFAULT_KNOBS if getattr(cfg, k) is not None}
    if not known and len(given) < len(DEFAULT_KNOBS):
        _say_defaults(fld.name)
    knobs |= given
    spacing = cfg.belief_spacing or cfg.belief_coarsening * fld.spacing
    axes = cell_axes(fld.extent, spacing)
    count = int(np.prod([len(a) for a in axes]))
    if count > MAX_CELLS:
        raise MbmarlError(f"infotaxis: a belief of {count:,} cells at spacing {spacing:g} is too "
                          f"large (limit {MAX_CELLS:,}); raise infotaxis.belief_coarsening or "
                          "belief_spacing")
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), 0).reshape(3, -1)
    p = env.default_params()
    edges = np.linspace(math.log(knobs["threshold"]), 0.0, cfg.bins + 1)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    h = knobs["heading"]
    # p's arrays may be traced (a controller is built inside the compiled evaluation)
    return Model(f32(cells), p.moves * p.step_size, p.upper,
                 p.detection_range, p.step_size, f32(0.5 * fld.spacing),
                 f32([math.cos(h), math.sin(h), 0.0]), f32(knobs["current"]),
                 f32(knobs["diffusivity"]), f32(math.log(knobs["threshold"])), f32(cfg.sigma),
                 f32(edges), p)


def _gap(m: Model, x):
    """``(dx, dy, dz)``, each ``[C]``: from every candidate cell to the point ``x [3]``."""
    return x[0] - m.cells[0], x[1] - m.cells[1], x[2] - m.cells[2]


def _near(m: Model, x):
    dx, dy, dz = _gap(m, x)
    return dx * dx + dy * dy + dz * dz <= m.detect**2


def log_mean_conc(m: Model, x):
    """``[C]`` log of the model's normalized mean concentration at ``x [3]``."""
    dx, dy, dz = _gap(m, x)
    r = jnp.maximum(jnp.sqrt(dx * dx + dy * dy + dz * dz), m.r_min)
    along = dx * m.wind[0] + dy * m.wind[1] + dz * m.wind[2]
    return jnp.maximum(-m.current * (r - along) / (2 * m.diffusivity) + jnp.log(m.r_min / r),
                       -80.0)


def log_likelihood(m: Model, x, y):
    """``[C]`` log P(reading y at x | source in each cell)."""
    mu = log_mean_conc(m, x)
    detected = norm.logpdf(jnp.log(jnp.maximum(y, 1e-30)), mu, m.sigma)
    missed = norm.logcdf((m.log_tau - mu) / m.sigma)
    return jnp.where(y > 0, detected, missed)


def normalize(logb):
    return logb - logsumexp(logb)


def rule_out(m: Model, logb, x):
    """Not found from ``x``: the cells within the detection range have probability 0."""
    return normalize(jnp.where(_near(m, x), NEG, logb))


def outcome_probs(m: Model, x):
    """``[O, C]`` P(outcome | source), outcome 0 below the threshold, then the bins. The
    normal CDF from ``erf`` (absolute error ~1e-7, which only outcomes that weigh nothing in
    an entropy notice): jax's tail-exact ``norm.cdf`` made it 5x slower on a CPU."""
    z = (m.edges[:, None] - log_mean_conc(m, x)) / m.sigma  # [bins + 1, C]
    cdf = 0.5 * (1.0 + jax.lax.erf(z * (1.0 / math.sqrt(2.0))))
    probs = jnp.concatenate([cdf[:1], jnp.diff(cdf, axis=0), 1.0 - cdf[-1:]], 0)
    return jnp.maximum(probs, 0.0)


def _spread(weights, logb):
    """Per row of ``weights [..., C]`` (unnormalized, >= 0): total mass Z and the entropy of
    weights / Z in nats, computed without normalizing (``logb``: log of the belief part)."""
    z = weights.sum(-1)
    safe = jnp.maximum(z, 1e-30)
    s = (weights * jnp.where(weights > 0, logb, 0.0)).sum(-1)
    return z, jnp.where(z > 0, jnp.log(safe) - s / safe, 0.0)


def choose_move(m: Model, key, logb, x, visited, space_aware: bool):
    """The action minimizing the expected entropy (or space-aware objective) after it. A
    move to a point whose reading the agent already has brings no new reading, only the
    not-found evidence there; exact ties are broken at random. The posterior of an outcome o
    is b(s) P(o | s) / Z_o with Z_o its probability, so each outcome's entropy is
    log Z_o - sum_s b P log(b P) / Z_o: no posterior is formed (nor any exponential)."""
    targets = jnp.clip(x + m.moves, 0.0, m.upper)  # [A, 3]
    known = visited[snap(m.env_params, targets)]  # [A]
    b = jnp.exp(logb)

    def score(xa, seen):
        near = _near(m, xa)
        rest = jnp.where(near, 0.0, b)  # [C], unnormalized: the not-found branch
        lrest = jnp.where(near, 0.0, logb)
        po = outcome_probs(m, xa)  # [O, C]
        joint = rest[None] * po
        log_po = jnp.log(jnp.maximum(po, 1e-30))
        weight, h = _spread(joint, lrest[None] + log_po)  # [O]: sums to 1 - P(found)
        w_seen, h_seen = _spread(rest, lrest)
        if space_aware:
            dx, dy, dz = _gap(m, xa)
            dist = (jnp.abs(dx) + jnp.abs(dy) + jnp.abs(dz)) / m.step

            def aware(w, z, h):  # log2(mean distance + 2^(H - 1) + 1/2), H in bits
                mean_d = (w * dist).sum(-1) / jnp.maximum(z, 1e-30)
                return jnp.log2(mean_d + 2.0 ** (h / math.log(2) - 1) + 0.5)

            val, val_seen = aware(joint, weight, h), aware(rest, w_seen, h_seen)
        else:
            val, val_seen = h, h_seen
        # finding the source leaves 0 (either objective)
        return jnp.where(seen, w_seen * val_seen, (weight * val).sum())

    vals = jax.vmap(score)(targets, known)
    return jnp.argmin(vals + 1e-6 * jax.random.uniform(key, vals.shape)).astype(jnp.int32)


class InfoState(NamedTuple):
    logb: jax.Array  # [n, C] each agent's belief
    heard: jax.Array  # [receiver, sender, 3] the sender's position behind its last fused reading
    visited: jax.Array  # [n, field points] where the agent has a reading (own or received)


def infotaxis_controller(m: Model, p, space_aware: bool = False) -> Controller:
    """Each agent fuses its own and the received readings, then takes its infotactic move."""

    def fuse(key, s: InfoState, obs):
        n = obs.shape[0]
        pos, y = obs[:, :3], obs[:, 3]
        arrived = (jax.random.uniform(key, (n, n)) >= p) | jnp.eye(n, dtype=bool)
        new = jnp.any(s.heard != pos[None], axis=-1)  # a sender's first reading at this place
        use = arrived & new  # [receiver, sender]
        ll = jax.vmap(lambda x, v: log_likelihood(m, x, v))(pos, y)  # [sender, C]
        logb = normalize_rows(s.logb + jnp.where(use[..., None], ll[None], 0.0).sum(1))
        logb = jax.vmap(lambda lb, x: rule_out(m, lb, x))(logb, pos)
        heard = jnp.where(use[..., None], pos[None], s.heard)
        idx = snap(m.env_params, pos)  # [sender]
        visited = s.visited.at[jnp.arange(n)[:, None], idx[None, :]].max(use)
        return InfoState(logb, heard, visited)

    def init(key, obs):
        n = obs.shape[0]
        c = m.cells.shape[1]
        logb = jnp.full((n, c), -jnp.log(c), jnp.float32)
        points = m.env_params.points.shape[0]
        return InfoState(logb, jnp.full((n, n, 3), jnp.nan, jnp.float32),
                         jnp.zeros((n, points), bool))

    def act(key, s: InfoState, obs):
        k_link, k_tie = jax.random.split(key)
        s = fuse(k_link, s, obs)
        keys = jax.random.split(k_tie, obs.shape[0])
        acts = jax.vmap(lambda k, lb, x, v: choose_move(m, k, lb, x, v, space_aware))(
            keys, s.logb, obs[:, :3], s.visited)
        return acts, s

    return Controller(registry.INFOTAXIS, init, act)


def normalize_rows(logb):
    return logb - logsumexp(logb, axis=-1, keepdims=True)


def memory_bytes(env, cfg: InfotaxisConfig | None, trials: int) -> float:
    """Episodes vmapped over trials: beliefs and the planning arrays per agent and trial."""
    cfg = cfg or InfotaxisConfig()
    spacing = cfg.belief_spacing or cfg.belief_coarsening * env.field.spacing
    cells = int(np.prod([len(a) for a in cell_axes(env.field.extent, spacing)]))
    points = env.field.points.shape[0]
    per_agent = cells * 4 * (2 + env.num_actions * (cfg.bins + 3)) + points
    return float(trials) * env.num_agents * per_agent


ALGORITHMS = [
    Algorithm(
        name=registry.INFOTAXIS,
        summary="infotaxis on a belief over the source, readings shared over the lossy link",
        config=InfotaxisConfig,
        needs=frozenset({"concentration", "comm"}),
        default=False,  # a belief per agent: minutes per 100 trials on the default field
        memory=memory_bytes,
        label=lambda cfg: "space-aware infotaxis" if cfg.space_aware else "infotaxis",
        controller=lambda params, inputs, cfg, env: infotaxis_controller(
            build_model(env, cfg), inputs.get("comm_loss", 0.5),
            bool(cfg.space_aware) if cfg else False),
    ),
]
