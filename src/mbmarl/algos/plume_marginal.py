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

So each hypothesis and cell keeps ``(mean e, M2)`` (merged by Welford's rule, stable in
float32; ``W`` is the agent's count of detections, the same for every cell, so the improper
prior's constant cancels) and the belief is the product of the exact increments of this
marginal likelihood, update by update. One update fuses every record a receiver takes in a
step at once, so it costs one marginal per receiver, however many records arrive. **Robust
where the model is wrong** as the plume belief is: each increment is mixed with a background
``(1 - eps) P + eps P_bg`` (a zero: 1/2; detections: a log density uniform over the prior's
dynamic range each, a first detection 1/2), which bounds what one surprising reading, or one
step's records together, takes from any cell. Every detection enters the statistics whole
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
import numpy as np
from jax.scipy.special import betaln
from jax.scipy.stats import norm

from mbmarl.algos import plume_belief as pb

EDGE_RANGE = (-8.0, 1.0)  # planning bins: log readings from 8 nats below to 1 above the highest
NONE_YET = 1e30  # the lowest and highest log readings before any detection


class Stats(NamedTuple):
    """What the detections fused so far say about the release, per hypothesis and cell."""

    weight: jax.Array  # [] W: the detections' count (the same for every cell)
    mean: jax.Array  # [K, C] their mean residual log y - m (the fitted log release)
    m2: jax.Array  # [K, C] sum of squared deviations from it
    lm: jax.Array  # [K, C] log_marginal of the above (kept: an increment is new - old)
    low: jax.Array  # [] lowest log reading detected (the threshold lies below it)
    high: jax.Array  # [] highest log reading detected (anchors the planning bins)


def empty(k: int, c: int) -> Stats:
    z = jnp.zeros((k, c), jnp.float32)
    return Stats(jnp.float32(0.0), z, z, z, jnp.float32(NONE_YET), jnp.float32(-NONE_YET))


def detected_any(st: Stats):
    return st.low < NONE_YET


def log_marginal(m: pb.Plume, weight, mean, m2, low):
    """``[K, C]`` log likelihood of the detections (``weight`` of them) with the release
    integrated out, up to a constant every hypothesis and cell shares (0 before any)."""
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


def _known_positive(x) -> bool | None:
    """Whether ``x > 0``, where ``x`` is known while tracing (None: a traced value)."""
    return None if isinstance(x, jax.core.Tracer) else bool(np.asarray(x) > 0)


def zero_increment(m: pb.Plume, mu):
    """``[K, C]`` log-likelihood increment of a zero where the unit release's log mean
    concentration is ``mu``: the same for every receiver (it reads no statistics).

    With a background (eps > 0) the mixture ``(1 - eps) Phi(z) + eps / 2`` is never below
    ``eps / 2``, so ``Phi`` from ``erfc`` (relative error ~1e-7, no tail series) and one log
    give it to float32's precision at a quarter of ``logcdf`` and ``logaddexp``'s time: every
    sender's zero is computed for every hypothesis and cell at every step."""
    z = (m.log_tau[:, None] - mu) / m.sigma
    if _known_positive(m.outlier):
        phi = 0.5 * jax.lax.erfc(-z * (1.0 / math.sqrt(2.0)))
        return jnp.log((1.0 - m.outlier) * phi + 0.5 * m.outlier)
    return _mixed(m, norm.logcdf(z), math.log(0.5))


class Records(NamedTuple):
    """One step's readings ``[S]`` (senders), computed once for every receiver."""

    ly: jax.Array  # [S] log readings
    hit: jax.Array  # [S] a detection (not a zero)
    e: jax.Array  # [S, K, C] residuals log y - m
    zeros: jax.Array  # [S, K, C] a zero's increment (zero_increment)
    pairs: jax.Array  # [2, P] the pairs i < j of senders
    spread: jax.Array  # [P, K, C] (e_i - e_j)^2: a batch's M2 exactly, without cancellation


def records(m: pb.Plume, mus, ys) -> Records:
    """The readings ``ys [S]`` where the unit release's log mean concentrations are
    ``mus [S, K, C]``."""
    ly = jnp.log(jnp.maximum(ys, 1e-37))
    e = ly[:, None, None] - mus
    n = ys.shape[0]
    pairs = jnp.array([(i, j) for i in range(n) for j in range(i + 1, n)] or
                      np.zeros((0, 2), int), jnp.int32).reshape(-1, 2).T
    return Records(ly, ys > 0, e, jax.vmap(lambda mu: zero_increment(m, mu))(mus), pairs,
                   (e[pairs[0]] - e[pairs[1]]) ** 2)


def merge(w_a, mean_a, m2_a, w_b, mean_b, m2_b):
    """``(count, mean, M2)`` of two batches' counts, means and sums of squared deviations
    (Chan et al.'s merge: stable in float32; a batch of 0 leaves the other as it was)."""
    total = w_a + w_b
    delta = mean_b - mean_a
    share = 1.0 / jnp.maximum(total, 1.0)
    return total, mean_a + delta * (w_b * share), m2_a + m2_b + delta * delta * (w_a * w_b * share)


def update(m: pb.Plume, st: Stats, rec: Records, use):
    """``(log-likelihood increment [K, C], new stats)`` of the records ``use [S]`` says to fuse.

    Each zero is mixed with the background alone; the detections of one update enter the
    statistics together (Welford's batch merge) and their joint increment is mixed with the
    background of as many readings: one update costs one marginal per receiver, however many
    records arrive. With ``eps = 0`` this is the exact posterior."""
    hit, miss = rec.hit & use, ~rec.hit & use
    f32 = rec.e.dtype
    w = hit.astype(f32)
    count = w.sum()
    safe = jnp.maximum(count, 1.0)
    mean_b = jnp.einsum("s,skc->kc", w, rec.e) / safe
    m2_b = jnp.einsum("p,pkc->kc", w[rec.pairs[0]] * w[rec.pairs[1]], rec.spread) / safe
    total, mean, m2 = merge(st.weight, st.mean, st.m2, count, mean_b, m2_b)
    low = jnp.minimum(st.low, jnp.where(hit, rec.ly, NONE_YET).min())
    high = jnp.maximum(st.high, jnp.where(hit, rec.ly, -NONE_YET).max())
    lm = log_marginal(m, total, mean, m2, low)
    first = ~detected_any(st)
    bg = count * m.log_bg_pos + jnp.where(first, math.log(0.5) - m.log_bg_pos, 0.0)
    det = jnp.where(count > 0, _mixed(m, lm - st.lm, bg), 0.0)
    after = Stats(total, mean, m2, lm, low, high)
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(count > 0, a, b), after, st)
    return det + jnp.einsum("s,skc->kc", miss.astype(f32), rec.zeros), new


def update_all(m: pb.Plume, st: Stats, rec: Records, use):
    """:func:`update` for every receiver (``st`` and ``use [R, S]`` with a leading receiver
    axis). Where no receiver fuses a detection this step (every step before the first one)
    the statistics stay and only the zeros' increments are summed: the marginal, the
    statistics' merge and the mixture are skipped (under a ``vmap`` over teams both run)."""
    def zeros_only():
        miss = (use & ~rec.hit[None]).astype(rec.zeros.dtype)
        return jnp.einsum("rs,skc->rkc", miss, rec.zeros), st

    return jax.lax.cond((use & rec.hit[None]).any(),
                        lambda: jax.vmap(lambda s, u: update(m, s, rec, u))(st, use), zeros_only)


def top(st: Stats, idx) -> Stats:
    """``st`` with only the hypotheses ``idx``."""
    return st._replace(mean=st.mean[idx], m2=st.m2[idx], lm=st.lm[idx])


def outcome_probs(m: pb.Plume, st: Stats, x, bins: int):
    """``[bins + 3, K, C]`` P(outcome of a reading at ``x`` | source, hypothesis): a zero, then
    the detection intervals (see the module docstring)."""
    mu = pb.log_mean_conc(m, x)
    p_zero = 0.5 * (1.0 + jax.lax.erf((m.log_tau[:, None] - mu) / m.sigma / math.sqrt(2.0)))
    edges = st.high + jnp.linspace(*EDGE_RANGE, bins + 1)
    sd = m.sigma * jnp.sqrt(1.0 + 1.0 / jnp.maximum(st.weight, 1e-6))
    below = 0.5 * (1.0 + jax.lax.erf((edges[:, None, None] - (mu + st.mean)[None])
                                     * (1.0 / (sd * math.sqrt(2.0)))))  # [bins + 1, K, C]
    below = jnp.where(detected_any(st), below, 1.0)  # no scale yet: a value says nothing
    # P(reading below each boundary): a zero, then a detection below each edge
    cum = jnp.concatenate([p_zero[None], p_zero[None] + (1.0 - p_zero)[None] * below], 0)
    probs = jnp.maximum(jnp.concatenate([cum[:1], jnp.diff(cum, axis=0), 1.0 - cum[-1:]], 0),
                        0.0)
    bg = jnp.concatenate([jnp.array([0.5]), jnp.full(bins + 2, 0.5 / (bins + 2))])
    return (1.0 - m.outlier) * probs + m.outlier * bg[:, None, None]


class Fit(NamedTuple):
    """How well the belief predicts an agent's readings against readings with no place in
    them (each an array ``[n]``, one per agent): what the readings so far were, and the sum of
    the log ratio. The reference draws every reading alike, wherever it is taken: a zero or a
    detection with a probability learned by Laplace's rule, a detection's log ``Normal(u,
    sigma)`` with ``u`` integrated out over the line as the belief's release is (so its first
    detection, like the belief's, says only that something was read)."""

    zeros: jax.Array
    hits: jax.Array
    mean: jax.Array  # the mean log detection
    m2: jax.Array  # its sum of squared deviations
    ratio: jax.Array  # sum of log P(records | belief) - log P(records | reference)


def fit_empty(n: int) -> Fit:
    z = jnp.zeros(n, jnp.float32)
    return Fit(z, z, z, z, z)


def _gauss(sigma, w, m2):
    """Log marginal of ``w`` log detections (sum of squared deviations ``m2``) under
    ``Normal(u, sigma)`` with a flat prior over ``u`` (up to a constant; 0 for none or one)."""
    s2 = sigma * sigma
    val = -m2 / (2 * s2) - 0.5 * jnp.log(jnp.maximum(w, 1.0)) - 0.5 * (w - 1) * jnp.log(
        2 * math.pi * s2)
    return jnp.where(w > 0, val, 0.0)


def fit_update(m: pb.Plume, f: Fit, rec: Records, use, log_pred) -> Fit:
    """``f`` after each receiver (``use [R, S]``) fused the records ``rec`` whose log
    predictive probability under its belief was ``log_pred [R]``."""
    w = (use & rec.hit[None]).astype(jnp.float32)
    d = w.sum(1)
    z = (use & ~rec.hit[None]).sum(1).astype(jnp.float32)
    mean_b = (w * rec.ly[None]).sum(1) / jnp.maximum(d, 1.0)
    m2_b = (w * (rec.ly[None] - mean_b[:, None]) ** 2).sum(1)
    total, mean, m2 = merge(f.hits, f.mean, f.m2, d, mean_b, m2_b)
    ref = (betaln(f.zeros + z + 1, total + 1) - betaln(f.zeros + 1, f.hits + 1)
           + _gauss(m.sigma, total, m2) - _gauss(m.sigma, f.hits, f.m2))
    return Fit(f.zeros + z, total, mean, m2, f.ratio + log_pred - ref)


def fit_per_reading(f: Fit):
    """``[n]`` nats per reading by which each agent's belief predicted its readings better
    than the reference (NaN for an agent that fused none): below 0, the plume model explains
    the readings worse than readings with no place in them."""
    n = f.zeros + f.hits
    return jnp.where(n > 0, f.ratio / jnp.maximum(n, 1.0), jnp.nan)
