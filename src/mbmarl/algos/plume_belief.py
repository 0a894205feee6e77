"""What a model-based searcher believes about a plume: K hypotheses of its physics and, under
each, the probability of a reading from a source in each candidate cell.

**The mean plume** of a point source at s in a uniform current U along heading theta with
diffusivity D (steady advection-diffusion), ``c(x | s) = q exp(-U (r - d.u) / 2D) r_min / r``
with d = x - s, r = max(|d|, r_min), q the release relative to the field's maximum (1 when
the model's peak is the field's maximum, as the fields are normalized to it).

**A reading** y is the concentration the sensor reports: a positive value above the threshold
tau, or 0 below it. Under hypothesis k, ``log y ~ Normal(log c_k(x | s), sigma)`` (turbulent
concentrations are roughly log-normal; sigma absorbs small model error) and a 0 has the
censored probability ``P(log y < log tau_k)``; a positive reading below tau_k is impossible
under k, which is how the threshold is learned.

**Robust to a wrong model**: the likelihood is a mixture ``(1 - eps) P_k + eps P_bg``, with
P_bg a reading that says nothing about the source (0 with probability 1/2, else log y uniform
between the lowest threshold and 0). We chose the mixture over tempering (raising every P_k
to a power below 1): tempering weakens the readings the model explains as much as the ones it
cannot, so a wrong model still drives the belief to zero where the source is, only more
slowly; the mixture bounds what one surprising reading can take away (at most log(eps / (1 -
eps)) against any cell) and keeps the full weight of the readings a hypothesis explains.

**Hypotheses** are the knobs (current, heading, diffusivity, release, threshold) drawn from
the prior box by a scrambled Halton sequence (seed 0: the same K for every run), so each knob
is spread over its range however many hypotheses there are; a knob whose bounds are equal is
known and held there. K = 1 is the prior's centre. Every array has a leading K axis: the
likelihood and its planning outcomes are one vectorized expression, not a loop.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.stats import norm

from mbmarl.support.errors import InputError

KNOBS = ("current", "heading", "diffusivity", "release", "threshold")
LOG_SCALE = frozenset({"diffusivity", "release", "threshold"})  # spread evenly in log
MAX_HYPOTHESES = 4096


class Physics(NamedTuple):
    """K hypotheses of the plume's physics, each knob an array [K]."""

    current: np.ndarray  # m/s
    heading: np.ndarray  # radians, 0 = +x
    diffusivity: np.ndarray  # m^2/s
    release: np.ndarray  # relative to the field's maximum
    threshold: np.ndarray  # relative to the field's maximum

    @property
    def count(self) -> int:
        return int(self.current.shape[0])


def one(knobs: dict) -> Physics:
    """A single hypothesis (the oracle's, or a user's who knows every knob)."""
    return Physics(*(np.array([float(knobs.get(k, 1.0))]) for k in KNOBS))


def check_prior(prior: dict[str, tuple[float, float]], count: int, section: str,
                labels: dict | None = None) -> None:
    """Bounds that can hold a hypothesis, and a count that can be drawn (``labels``: what a
    knob's bounds are called where they are not ``prior_<knob>``)."""
    if not 1 <= count <= MAX_HYPOTHESES:
        raise InputError(f"{section}: hypotheses must be 1..{MAX_HYPOTHESES}, got {count}")
    for k, (lo, hi) in prior.items():
        name = (labels or {}).get(k, f"prior_{k}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"{section}: {name} must be finite, got [{lo}, {hi}]")
        if lo > hi:
            raise InputError(f"{section}: {name} [{lo}, {hi}] excludes every hypothesis "
                              "(lower bound above the upper)")
        floor = {"current": 0.0, "heading": -math.inf}.get(k)
        if floor is not None and lo < floor:
            raise InputError(f"{section}: {name} must be >= {floor:g}, got [{lo}, {hi}]")
        if floor is None and lo <= 0:
            raise InputError(f"{section}: {name} must be positive, got [{lo}, {hi}]")
        if k == "threshold" and hi >= 1:
            why = "the release" if labels and k in labels else "the field's maximum"
            raise InputError(f"{section}: {name} must lie below 1 ({why}), got [{lo}, {hi}]")


def draw(prior: dict[str, tuple[float, float]], count: int) -> Physics:
    """``count`` hypotheses spread over the prior box (see the module docstring)."""
    free = [k for k in KNOBS if prior[k][1] > prior[k][0]]

    def spread(k, u):
        lo, hi = prior[k]
        if k in LOG_SCALE:
            return np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo)))
        return lo + u * (hi - lo)

    u = np.full((count, len(KNOBS)), 0.5)
    if count > 1 and free:
        from scipy.stats import qmc

        u[:, [KNOBS.index(k) for k in free]] = qmc.Halton(len(free), seed=0).random(count)
    return Physics(*(spread(k, u[:, i]) for i, k in enumerate(KNOBS)))


class Plume(NamedTuple):
    """The observation model on the belief's cells, as device arrays."""

    cells: jax.Array  # [3, C] candidate sources (cells by axis: XLA vectorizes the long axis)
    r_min: jax.Array
    wind: jax.Array  # [K, 3] unit vector of each hypothesis's current
    decay: jax.Array  # [K] U / 2D: the plume's crosswind decay per metre
    log_q: jax.Array  # [K]
    log_tau: jax.Array  # [K]
    sigma: jax.Array
    outlier: jax.Array  # eps of the mixture
    edges: jax.Array  # [bins + 1] log-concentration bin edges, from the lowest log tau up to 0
    log_bg_pos: jax.Array  # log density of a positive reading's log under the background


def plume_arrays(cells, r_min: float, phys: Physics, sigma: float, outlier: float,
                 bins: int, top: float = 0.0) -> dict:
    """:class:`Plume`'s fields as float32 numpy arrays (what a bundle stores; numpy, so it
    can be built where a computation is being traced). ``top``: the log of the highest
    reading the outcome bins reach (0: the field's maximum, readings relative to it)."""
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    low = float(np.log(phys.threshold).min())
    wind = np.stack([np.cos(phys.heading), np.sin(phys.heading), np.zeros(phys.count)], 1)
    return dict(zip(Plume._fields, (
        f32(cells), f32(r_min), f32(wind), f32(phys.current / (2 * phys.diffusivity)),
        f32(np.log(phys.release)), f32(np.log(phys.threshold)), f32(sigma), f32(outlier),
        f32(np.linspace(low, top, bins + 1)), f32(math.log(0.5 / (top - low)))), strict=True))


def plume(cells, r_min: float, phys: Physics, sigma: float, outlier: float, bins: int,
          top: float = 0.0) -> Plume:
    arrays = plume_arrays(cells, r_min, phys, sigma, outlier, bins, top)
    return Plume(*(jnp.asarray(v) for v in arrays.values()))


def hypotheses(m: Plume, idx) -> Plume:
    """``m`` with only the hypotheses ``idx`` (the arrays with a leading K axis)."""
    return m._replace(wind=m.wind[idx], decay=m.decay[idx], log_q=m.log_q[idx],
                      log_tau=m.log_tau[idx])


def gap(m: Plume, x):
    """``(dx, dy, dz)``, each ``[C]``: from every candidate cell to the point ``x [3]``."""
    return x[0] - m.cells[0], x[1] - m.cells[1], x[2] - m.cells[2]


def log_mean_conc(m: Plume, x):
    """``[K, C]`` log of each hypothesis's mean concentration at ``x [3]``."""
    dx, dy, dz = gap(m, x)
    r = jnp.maximum(jnp.sqrt(dx * dx + dy * dy + dz * dz), m.r_min)
    w = m.wind[:, :, None]
    along = w[:, 0] * dx + w[:, 1] * dy + w[:, 2] * dz  # [K, C]
    value = -m.decay[:, None] * (r - along) + jnp.log(m.r_min / r) + m.log_q[:, None]
    return jnp.maximum(value, -80.0)


def _mix(m: Plume, log_model, log_bg):
    if_model = jnp.log1p(-m.outlier) + log_model
    return jnp.where(m.outlier > 0, jnp.logaddexp(if_model, jnp.log(m.outlier) + log_bg),
                     log_model)


def log_likelihood(m: Plume, x, y):
    """``[K, C]`` log P(reading y at x | source in each cell, hypothesis k)."""
    mu = log_mean_conc(m, x)
    lt = m.log_tau[:, None]
    ly = jnp.log(jnp.maximum(y, 1e-30))
    detected = jnp.where(ly >= lt, norm.logpdf(ly, mu, m.sigma), -jnp.inf)
    missed = norm.logcdf((lt - mu) / m.sigma)
    model = jnp.where(y > 0, detected, missed)
    return jnp.maximum(_mix(m, model, jnp.where(y > 0, m.log_bg_pos, math.log(0.5))), -1e30)


def outcome_probs(m: Plume, x):
    """``[O, K, C]`` P(outcome | source, hypothesis): outcome 0 a reading of 0 (below the
    hypothesis's threshold), then the bins of log concentration shared by all hypotheses,
    then above the field's maximum. A bin below a hypothesis's threshold is impossible under
    it. The normal CDF from ``erf`` (absolute error ~1e-7, which only outcomes that weigh
    nothing in an entropy notice): jax's tail-exact ``norm.cdf`` made it 5x slower on a CPU."""
    mu = log_mean_conc(m, x)
    lt = m.log_tau[:, None]
    e = jnp.maximum(m.edges[:, None, None], lt[None])  # [bins + 1, K, 1]
    cdf = 0.5 * (1.0 + jax.lax.erf((e - mu[None]) / m.sigma * (1.0 / math.sqrt(2.0))))
    probs = jnp.maximum(jnp.concatenate([cdf[:1], jnp.diff(cdf, axis=0), 1.0 - cdf[-1:]], 0),
                        0.0)
    width = jnp.diff(m.edges)
    bg = jnp.concatenate([jnp.array([0.5]), 0.5 * width / width.sum(), jnp.zeros(1)])
    return (1.0 - m.outlier) * probs + m.outlier * bg[:, None, None]
