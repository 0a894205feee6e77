"""The plume belief's arithmetic in numpy alone, float32 as the compiled searcher computes it:
:mod:`mbmarl.algos.plume_belief` (the likelihood of a reading and the planning outcomes) and
:mod:`mbmarl.algos.plume_marginal` (the release integrated out: its statistics, their merge,
the marginal likelihood). Each function names the compiled one it follows; the docstrings
there say why. ``p`` is a dict of the plume's constants (:class:`mbmarl.algos.plume_belief.
Plume`'s fields, numpy). ``erf`` is a Chebyshev fit (absolute error below 4e-7 in float32), so a
probability here and there differs from XLA's in its seventh digit. Imports numpy only."""

from __future__ import annotations

import math

import numpy as np

F32 = np.float32
NONE_YET = F32(1e30)  # as plume_marginal's
EDGE_RANGE = (-8.0, 1.0)  # as plume_marginal's
_SQRT_HALF = F32(1 / math.sqrt(2.0))
# the constants a reading's likelihood reads (plume_belief.Plume's fields but the bins' edges)
PLUME_LIKELIHOOD = ("cells", "r_min", "wind", "decay", "log_q", "log_tau", "sigma", "outlier",
                    "log_bg_pos")


_ERFC = (0.17087277, -0.82215223, 1.48851587, -1.13520398, 0.27886807, -0.18628806,
         0.09678418, 0.37409196, 1.00002368, -1.26551223)  # highest power first


def erfc_series(t):
    """Numerical Recipes' Chebyshev fit of erfc: ``erfc(x) = t exp(-x^2 + series(t))`` with
    ``t = 1 / (1 + x / 2)``, ``x >= 0`` (fractional error below 1.2e-7 everywhere); by Horner's
    rule in place, in the dtype of ``t`` (the belief's arrays are large: each temporary costs a
    pass)."""
    poly = np.full_like(t, _ERFC[0])
    for c in _ERFC[1:]:
        poly *= t
        poly += t.dtype.type(c)
    return poly


def log_ndtr(z):
    """``log Phi(z)``, finite far into the lower tail: erfc by :func:`erfc_series`, whose
    logarithm is taken in closed form. In the dtype of ``z`` (float32 on the robot's hot
    path)."""
    z = np.asarray(z)
    x = np.abs(z) * z.dtype.type(1 / math.sqrt(2.0))
    t = 1 / (1 + z.dtype.type(0.5) * x)
    log_erfc = np.log(t) - x * x + erfc_series(t)  # log erfc(|z| / sqrt 2)
    lower = z.dtype.type(math.log(0.5)) + log_erfc  # z < 0: Phi = erfc / 2
    upper = np.log1p(-0.5 * np.exp(log_erfc)).astype(z.dtype)  # z >= 0: Phi = 1 - erfc / 2
    return np.where(z < 0, lower, upper)


def _erfc_abs(a):
    """``erfc(a)`` for ``a >= 0`` (the fit of :func:`erfc_series`), in place."""
    a = np.asarray(a, F32)
    t = F32(0.5) * a
    t += 1
    np.reciprocal(t, out=t)
    poly = erfc_series(t)
    poly -= a * a
    np.exp(poly, out=poly)
    poly *= t
    return poly


def erf(x):
    x = np.asarray(x, F32)
    return (np.sign(x) * (1 - _erfc_abs(np.abs(x)))).astype(F32)


def erfc(x):
    x = np.asarray(x, F32)
    c = _erfc_abs(np.abs(x))
    return np.where(x >= 0, c, 2 - c).astype(F32)


def logsumexp(x, axis=None):
    top = np.max(x, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0).astype(F32)
    out = np.log(np.sum(np.exp(x - top), axis=axis, keepdims=True)) + top
    return (out.reshape(()) if axis is None else np.squeeze(out, axis)).astype(F32)


def log_mean_conc(p: dict, x):
    """``[K, C]`` as ``plume_belief.log_mean_conc`` (in place: the records' plumes are the
    runtime's largest arrays)."""
    c = p["cells"]
    dx, dy, dz = F32(x[0]) - c[0], F32(x[1]) - c[1], F32(x[2]) - c[2]
    r = np.maximum(np.sqrt(dx * dx + dy * dy + dz * dz), p["r_min"])
    w = p["wind"][:, :, None]
    value = w[:, 0] * dx
    value += w[:, 1] * dy
    value += w[:, 2] * dz  # along the current
    np.subtract(r, value, out=value)
    value *= -p["decay"][:, None]
    value += np.log(p["r_min"] / r)
    value += p["log_q"][:, None]
    return np.maximum(value, F32(-80.0), out=value)


def near(p: dict, x, detect2: float):
    """``[C]``: the cells within the detection range of ``x``."""
    c = p["cells"]
    dx, dy, dz = F32(x[0]) - c[0], F32(x[1]) - c[1], F32(x[2]) - c[2]
    return dx * dx + dy * dy + dz * dz <= F32(detect2)


def _mixed(p: dict, log_model, log_bg):
    """``log((1 - eps) P + eps P_bg)`` (``logaddexp`` by its max and ``log1p``: numpy's own
    is several times slower in float32)."""
    eps = float(p["outlier"])
    if eps <= 0:
        return log_model
    a = F32(math.log1p(-eps)) + log_model
    b = np.broadcast_to(F32(math.log(eps)) + np.asarray(log_bg, F32), a.shape)
    hi = np.maximum(a, b)
    with np.errstate(invalid="ignore"):  # -inf - -inf cannot happen: b is finite
        return (hi + np.log1p(np.exp(-np.abs(a - b)))).astype(F32)


def log_likelihood(p: dict, x, y: float):
    """``[K, C]`` as ``plume_belief.log_likelihood`` (the release among the hypotheses)."""
    mu = log_mean_conc(p, x)
    lt = p["log_tau"][:, None]
    sigma = p["sigma"]
    if y > 0:
        ly = F32(math.log(max(y, 1e-30)))
        z = (ly - mu) / sigma
        model = np.where(ly >= lt, F32(-0.5) * z * z - np.log(sigma) - F32(
            0.5 * math.log(2 * math.pi)), F32(-np.inf))
        bg = p["log_bg_pos"]
    else:
        model, bg = log_ndtr(((lt - mu) / sigma).astype(F32)), F32(math.log(0.5))
    return np.maximum(_mixed(p, model, bg), F32(-1e30)).astype(F32)


def outcome_probs(p: dict, x):
    """``[bins + 2, K, C]`` as ``plume_belief.outcome_probs``."""
    mu = log_mean_conc(p, x)
    lt = p["log_tau"][:, None]
    e = np.maximum(p["edges"][:, None, None], lt[None])
    cdf = F32(0.5) * (1 + erf((e - mu[None]) / p["sigma"] * _SQRT_HALF))
    probs = np.maximum(np.concatenate([cdf[:1], np.diff(cdf, axis=0), 1 - cdf[-1:]], 0), 0)
    width = np.diff(p["edges"])
    bg = np.concatenate([[0.5], 0.5 * width / width.sum(), [0.0]]).astype(F32)
    eps = p["outlier"]
    return ((1 - eps) * probs + eps * bg[:, None, None]).astype(F32)


class Stats:
    """``plume_marginal.Stats`` of one agent: the detections' count, per hypothesis and cell
    their mean residual and M2 and the log marginal, the lowest and highest log reading."""

    def __init__(self, k: int, c: int):
        z = np.zeros((k, c), F32)
        self.weight, self.mean, self.m2, self.lm = F32(0), z, z.copy(), z.copy()
        self.low, self.high = NONE_YET, -NONE_YET

    @property
    def detected(self) -> bool:
        return bool(self.low < NONE_YET)


def zero_increment(p: dict, mu):
    """``[K, C]`` as ``plume_marginal.zero_increment``."""
    z = (p["log_tau"][:, None] - mu) / p["sigma"]
    eps = p["outlier"]
    if eps > 0:
        phi = F32(0.5) * erfc(-z * _SQRT_HALF)
        return np.log((1 - eps) * phi + F32(0.5) * eps).astype(F32)
    return _mixed(p, log_ndtr(z.astype(F32)), F32(math.log(0.5)))


def log_marginal(p: dict, weight, mean, m2, low):
    """``[K, C]`` as ``plume_marginal.log_marginal``."""
    if not weight > 0:
        return np.zeros_like(mean)
    sigma = p["sigma"]
    s2 = sigma * sigma
    w = F32(max(weight, 1e-12))
    u = (low - p["log_tau"][:, None] - mean) * np.sqrt(w) / sigma
    return (-m2 / (2 * s2) - F32(0.5) * np.log(w) - F32(0.5) * (w - 1) * np.log(
        F32(2 * math.pi) * s2) + log_ndtr(u.astype(F32))).astype(F32)


def marginal_gain(p: dict, st: Stats, mus, ys, zero=None) -> tuple[np.ndarray, Stats]:
    """``(log-likelihood increment [K, C], stats after)`` of fusing the readings ``ys [S]``
    whose unit release's log mean concentrations are ``mus [S, K, C]``, as one
    ``plume_marginal.update``; ``zero(s)``: record s's zero increment, where known."""
    ys = np.asarray(ys, F32)
    ly = np.log(np.maximum(ys, F32(1e-37)))
    gain = np.zeros(st.mean.shape, F32)
    for s in np.flatnonzero(ys <= 0):
        gain += zero_increment(p, mus[s]) if zero is None else zero(int(s))
    hits = np.flatnonzero(ys > 0)
    if not len(hits):
        return gain, st
    e = ly[hits][:, None, None] - mus[hits]
    count = F32(len(hits))
    mean_b = e.sum(0) / count
    m2_b = np.zeros_like(mean_b)
    for i in range(len(hits)):  # over pairs: a batch's M2 without cancellation
        for j in range(i + 1, len(hits)):
            m2_b += (e[i] - e[j]) ** 2
    m2_b /= count
    total = st.weight + count
    delta = mean_b - st.mean
    share = F32(1) / max(total, F32(1))
    new = Stats(*st.mean.shape)
    new.weight = F32(total)
    new.mean = (st.mean + delta * (count * share)).astype(F32)
    new.m2 = (st.m2 + m2_b + delta * delta * (st.weight * count * share)).astype(F32)
    new.low = F32(min(st.low, ly[hits].min()))
    new.high = F32(max(st.high, ly[hits].max()))
    new.lm = log_marginal(p, new.weight, new.mean, new.m2, new.low)
    bg = count * p["log_bg_pos"] + (F32(math.log(0.5)) - p["log_bg_pos"]
                                    if not st.detected else F32(0))
    return (gain + _mixed(p, new.lm - st.lm, bg)).astype(F32), new


def marginal_outcome_probs(p: dict, st: Stats, idx, x, bins: int):
    """``[bins + 3, M, C]`` as ``plume_marginal.outcome_probs``, on the hypotheses ``idx``
    (``p`` already restricted to them)."""
    mu = log_mean_conc(p, x)
    sigma = p["sigma"]
    p_zero = F32(0.5) * (1 + erf((p["log_tau"][:, None] - mu) / sigma / F32(math.sqrt(2.0))))
    if st.detected:
        edges = (st.high + np.linspace(*EDGE_RANGE, bins + 1)).astype(F32)
        sd = sigma * np.sqrt(F32(1) + F32(1) / max(st.weight, F32(1e-6)))
        below = F32(0.5) * (1 + erf((edges[:, None, None] - (mu + st.mean[idx])[None])
                                    * (F32(1) / (sd * F32(math.sqrt(2.0))))))
    else:  # no scale yet: a value says nothing
        below = np.ones((bins + 1, *mu.shape), F32)
    cum = np.concatenate([p_zero[None], p_zero[None] + (1 - p_zero)[None] * below], 0)
    probs = np.maximum(np.concatenate([cum[:1], np.diff(cum, axis=0), 1 - cum[-1:]], 0), 0)
    bg = np.concatenate([[0.5], np.full(bins + 2, 0.5 / (bins + 2))]).astype(F32)
    eps = p["outlier"]
    return ((1 - eps) * probs + eps * bg[:, None, None]).astype(F32)
