"""The plume belief with the release integrated out: readings in the sensor's own units.

:mod:`mbmarl.algos.plume_belief`'s model puts a reading at ``log y ~ Normal(log q + m, sigma)``
with ``m = log c1(x | s)`` the log mean concentration of a unit release and ``q`` the release.
No robot knows ``q`` in its sensor's units (the field's peak is the answer's scale), so here
``u = log q`` has a flat prior over the whole line (scale-invariant: multiplying every reading
by a constant shifts ``u`` and changes no posterior) and is integrated out in closed form:

- **a zero** (below the threshold ``tau``): ``P = Phi((rho - m) / sigma)`` with
  ``rho = log(tau / q)`` the threshold relative to the release, a dimensionless knob (the
  plume's dynamic range) that the hypotheses carry in place of ``q`` and ``tau``
  (``contrast = tau / q``); it does not depend on ``u``;
- **the detections** ``l_j = log y_j``, residuals ``e_j = l_j - m_j``: ``prod_j N(e_j; u,
  sigma)`` integrated over ``u <= min_j l_j - rho`` (every detection lies above the
  threshold) is ``(2 pi sigma^2)^(-(W-1)/2) W^(-1/2) exp(-M2 / 2 sigma^2)
  Phi((min l - rho - mean e) sqrt(W) / sigma)``, ``W`` their count, ``mean e`` and ``M2``
  their mean and sum of squared deviations. The first detection alone gives
  ``Phi((m - rho) / sigma)``: that something was read, not how much (its value sets the
  scale).

So each hypothesis and cell keeps ``(mean e, M2)`` (Welford's update, stable in float32; ``W``
is the agent's count of detections, the same for every cell, so the improper prior's constant
cancels) and the belief is the product of the exact increments of this marginal likelihood,
reading by reading. **Robust where the model is wrong** as the plume belief is: each
increment is mixed with a background ``(1 - eps) P + eps P_bg`` (a zero or a first detection:
1/2; a later detection: a log density uniform over the prior's dynamic range), which bounds
what one surprising reading takes from any cell. Every detection enters the statistics whole
(weighting it by the model's share would make ``W`` differ between cells, and with it the
improper constant). With ``eps = 0`` the belief is the exact posterior whatever the order of
the readings.

**Planning** outcomes: a zero, or a detection in one of ``bins + 2`` intervals of log reading
whose edges sit at fixed offsets (:data:`EDGE_RANGE`) from the highest reading fused so far
(readings anchor the bins; nothing else knows their units). Under each hypothesis and cell a
detection's log reading is predicted ``Normal(m + mean e, sigma sqrt(1 + 1 / W))``; before the
first detection a value says nothing, so all of a detection falls in one outcome.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.stats import norm

from mbmarl.algos import plume_belief as pb

EDGE_RANGE = (-8.0, 1.0)  # planning bins: log readings from 8 nats below to 1 above the highest
NONE_YET = 1e30  # the lowest and highest log readings before any detection


class Stats(NamedTuple):
    """What the detections fused so far say about the release, per hypothesis and cell."""

    weight: jax.Array  # [K, C] W: the detections' total weight
    mean: jax.Array  # [K, C] their weighted mean residual log y - m (the fitted log release)
    m2: jax.Array  # [K, C] weighted sum of squared deviations from it
    low: jax.Array  # [] lowest log reading detected (the threshold lies below it)
    high: jax.Array  # [] highest log reading detected (anchors the planning bins)


def empty(k: int, c: int) -> Stats:
    z = jnp.zeros((k, c), jnp.float32)
    return Stats(z, z, z, jnp.float32(NONE_YET), jnp.float32(-NONE_YET))


def detected_any(st: Stats):
    return st.low < NONE_YET


def log_marginal(m: pb.Plume, weight, mean, m2, low):
    """``[K, C]`` log likelihood of the detections with the release integrated out, up to a
    constant every hypothesis and cell shares (0 before any detection)."""
    s2 = m.sigma * m.sigma
    w = jnp.maximum(weight, 1e-12)
    u = (low - m.log_tau[:, None] - mean) * jnp.sqrt(w) / m.sigma
    val = (-m2 / (2.0 * s2) - 0.5 * jnp.log(w) - 0.5 * (w - 1.0) * jnp.log(2 * math.pi * s2)
           + norm.logcdf(u))
    return jnp.where(weight > 0, val, 0.0)


def _mixed(m: pb.Plume, log_model, log_bg):
    """``log((1 - eps) P + eps P_bg)``."""
    if_model = jnp.log1p(-m.outlier) + log_model
    return jnp.where(m.outlier > 0, jnp.logaddexp(if_model, jnp.log(m.outlier) + log_bg),
                     log_model)


def update(m: pb.Plume, st: Stats, mu, y):
    """``(log-likelihood increment [K, C], new stats)`` of the reading ``y`` where the unit
    release's log mean concentration is ``mu [K, C]``."""
    rho = m.log_tau[:, None]
    zero = _mixed(m, norm.logcdf((rho - mu) / m.sigma), math.log(0.5))
    ly = jnp.log(jnp.maximum(y, 1e-37))
    e = ly - mu
    low = jnp.minimum(st.low, ly)
    w1 = st.weight + 1.0
    mean1 = st.mean + (e - st.mean) / w1
    m2_1 = st.m2 + (e - st.mean) * (e - mean1)
    delta = (log_marginal(m, w1, mean1, m2_1, low)
             - log_marginal(m, st.weight, st.mean, st.m2, st.low))
    first = ~detected_any(st)
    det = _mixed(m, delta, jnp.where(first, math.log(0.5), m.log_bg_pos))
    after = Stats(w1, mean1, m2_1, low, jnp.maximum(st.high, ly))
    hit = y > 0
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), after, st)
    return jnp.where(hit, det, zero), new


def top(st: Stats, idx) -> Stats:
    """``st`` with only the hypotheses ``idx``."""
    return st._replace(weight=st.weight[idx], mean=st.mean[idx], m2=st.m2[idx])


def outcome_probs(m: pb.Plume, st: Stats, x, bins: int):
    """``[bins + 3, K, C]`` P(outcome of a reading at ``x`` | source, hypothesis): a zero, then
    the detection intervals (see the module docstring)."""
    mu = pb.log_mean_conc(m, x)
    p_zero = 0.5 * (1.0 + jax.lax.erf((m.log_tau[:, None] - mu) / m.sigma / math.sqrt(2.0)))
    edges = st.high + jnp.linspace(*EDGE_RANGE, bins + 1)
    sd = m.sigma * jnp.sqrt(1.0 + 1.0 / jnp.maximum(st.weight, 1e-6))
    cdf = 0.5 * (1.0 + jax.lax.erf((edges[:, None, None] - (mu + st.mean)[None]) / sd[None]
                                   / math.sqrt(2.0)))
    seen = jnp.concatenate([cdf[:1], jnp.diff(cdf, axis=0), 1.0 - cdf[-1:]], 0)
    unseen = jnp.zeros_like(seen).at[0].set(1.0)  # no scale yet: a value says nothing
    det = jnp.maximum(jnp.where(detected_any(st), seen, unseen), 0.0)
    probs = jnp.concatenate([p_zero[None], (1.0 - p_zero)[None] * det], 0)
    bg = jnp.concatenate([jnp.array([0.5]), jnp.full(bins + 2, 0.5 / (bins + 2))])
    return (1.0 - m.outlier) * probs + m.outlier * bg[:, None, None]
