"""The fitted-model oracle (``infotaxis.model = "fitted"``): the one hypothesis of the model
class that best explains the whole field, given to the searcher.

It reads what no user has (every reading of the field and the source's position), so it is a
reference, reported as an oracle: what the searcher could do if its model were the best the
model class allows on this field. The knobs (current, heading, diffusivity, contrast) maximize
the likelihood of the field's readings with the source at the field's maximum and the release
integrated out (:mod:`mbmarl.algos.plume_marginal`, no outlier term): the best of
:data:`CANDIDATES` hypotheses spread over the prior box, then refined by Nelder-Mead inside it.
At most :data:`MAX_POINTS` of the field's points are used (a fixed random subset).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.stats import norm

from mbmarl.algos import plume_belief as pb

CANDIDATES = 1024
MAX_POINTS = 20_000


@jax.jit
def _log_lik(gaps, y, r_min, current, heading, diffusivity, contrast, sigma):
    """``[K]`` log likelihood of the readings ``y [N]`` at ``gaps [3, N]`` from the source,
    the release integrated out (up to a constant every hypothesis shares)."""
    wind = jnp.stack([jnp.cos(heading), jnp.sin(heading), jnp.zeros_like(heading)], 1)
    r = jnp.maximum(jnp.sqrt((gaps * gaps).sum(0)), r_min)  # [N]
    along = wind @ gaps  # [K, N]
    mu = jnp.maximum(-(current / (2 * diffusivity))[:, None] * (r - along)
                     + jnp.log(r_min / r), -80.0)
    rho = jnp.log(contrast)[:, None]
    hit = y > 0
    zeros = jnp.where(hit, 0.0, norm.logcdf((rho - mu) / sigma)).sum(1)
    ly = jnp.log(jnp.maximum(y, 1e-37))
    n = jnp.maximum(hit.sum(), 1)
    e = jnp.where(hit, ly - mu, 0.0)
    mean = e.sum(1) / n
    m2 = jnp.where(hit, (ly - mu - mean[:, None]) ** 2, 0.0).sum(1)
    low = jnp.where(hit, ly, jnp.inf).min()
    det = -m2 / (2 * sigma**2) + norm.logcdf((low - rho[:, 0] - mean) * jnp.sqrt(n) / sigma)
    return zeros + jnp.where(hit.any(), det, 0.0)


def fitted_physics(fld, cfg) -> pb.Physics:
    """One hypothesis (release 1, threshold slot = contrast) fitted to the whole field."""
    from scipy.optimize import minimize

    pts = np.asarray(fld.points, np.float64) - np.asarray(fld.lower)
    y = np.asarray(fld.conc, np.float64)
    if len(y) > MAX_POINTS:
        keep = np.random.default_rng(0).choice(len(y), MAX_POINTS, replace=False)
        pts, y = pts[keep], y[keep]
    gaps = jnp.asarray((pts - (np.asarray(fld.source) - np.asarray(fld.lower))).T, jnp.float32)
    yj, r_min, sigma = jnp.asarray(y, jnp.float32), 0.5 * fld.spacing, float(cfg.sigma)
    box = cfg.prior()
    cand = pb.draw(box, CANDIDATES)
    ll = np.asarray(_log_lik(gaps, yj, r_min, *(jnp.asarray(getattr(cand, k), jnp.float32)
                                                for k in ("current", "heading", "diffusivity",
                                                          "threshold")), sigma))
    best = int(np.argmax(ll))
    # refine in (current, heading, log diffusivity, log contrast), clipped to the box
    lo = np.array([box["current"][0], box["heading"][0], math.log(box["diffusivity"][0]),
                   math.log(box["threshold"][0])])
    hi = np.array([box["current"][1], box["heading"][1], math.log(box["diffusivity"][1]),
                   math.log(box["threshold"][1])])

    def knobs(v):
        v = np.clip(v, lo, hi)
        return v[0], v[1], math.exp(v[2]), math.exp(v[3])

    def loss(v):
        args = (jnp.asarray([k], jnp.float32) for k in knobs(v))
        return -float(_log_lik(gaps, yj, r_min, *args, sigma)[0])

    start = np.array([cand.current[best], cand.heading[best], math.log(cand.diffusivity[best]),
                      math.log(cand.threshold[best])])
    v = minimize(loss, start, method="Nelder-Mead",
                 options={"maxiter": 400, "xatol": 1e-3, "fatol": 1e-3}).x
    c, h, d, k = knobs(v) if loss(v) <= -ll[best] else knobs(start)
    return pb.Physics(*(np.array([float(x)]) for x in (c, h, d, 1.0, k)))
