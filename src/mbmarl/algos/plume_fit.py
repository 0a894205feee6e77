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
from mbmarl.algos import plume_marginal as pm

CANDIDATES = 1024
MAX_POINTS = 20_000


@jax.jit
def _log_lik(m: pb.Plume, y):
    """``[K]`` log likelihood of the readings ``y [N]`` from a source at the origin of the
    model's cells (each the source minus a reading's place: the plume's own mean
    concentration, :func:`mbmarl.algos.plume_belief.log_mean_conc`), the release integrated out
    as the belief does (:func:`mbmarl.algos.plume_marginal.log_marginal`), no outlier term."""
    mu = pb.log_mean_conc(m, jnp.zeros(3, jnp.float32))  # [K, N]
    hit = y > 0
    zeros = jnp.where(hit, 0.0, norm.logcdf((m.log_tau[:, None] - mu) / m.sigma)).sum(1)
    ly = jnp.log(jnp.maximum(y, 1e-37))
    n = hit.sum().astype(mu.dtype)
    e = jnp.where(hit, ly - mu, 0.0)
    mean = e.sum(1, keepdims=True) / jnp.maximum(n, 1.0)
    m2 = jnp.where(hit, (ly - mu - mean) ** 2, 0.0).sum(1, keepdims=True)
    low = jnp.where(hit, ly, pm.NONE_YET).min()
    return zeros + pm.log_marginal(m, n, mean, m2, low)[:, 0]


def fitted_physics(fld, cfg) -> pb.Physics:
    """One hypothesis (release 1, threshold slot = contrast) fitted to the whole field. It may
    be called while a program is traced (a run builds each seed's controller inside a
    ``lax.map``): the fit reads only the field, so it runs at once, with numbers, not traced."""
    with jax.ensure_compile_time_eval():
        return _fit(fld, cfg)


def _fit(fld, cfg) -> pb.Physics:
    from scipy.optimize import minimize

    pts = np.asarray(fld.points, np.float64) - np.asarray(fld.lower)
    y = np.asarray(fld.conc, np.float64)
    if len(y) > MAX_POINTS:
        keep = np.random.default_rng(0).choice(len(y), MAX_POINTS, replace=False)
        pts, y = pts[keep], y[keep]
    cells = (np.asarray(fld.source) - np.asarray(fld.lower) - pts).T  # source minus place
    yj = jnp.asarray(y, jnp.float32)

    def log_lik(phys: pb.Physics):
        return _log_lik(pb.plume(cells, 0.5 * fld.spacing, phys, float(cfg.sigma), 0.0, 1), yj)

    box = cfg.prior()
    cand = pb.draw(box, CANDIDATES)
    ll = np.asarray(log_lik(cand))
    best = int(np.argmax(ll))
    # refine in (current, heading, log diffusivity, log contrast), clipped to the box
    lo = np.array([box["current"][0], box["heading"][0], math.log(box["diffusivity"][0]),
                   math.log(box["threshold"][0])])
    hi = np.array([box["current"][1], box["heading"][1], math.log(box["diffusivity"][1]),
                   math.log(box["threshold"][1])])

    def knobs(v):
        v = np.clip(v, lo, hi)
        return v[0], v[1], math.exp(v[2]), math.exp(v[3])

    def one(v) -> pb.Physics:
        c, h, d, k = knobs(v)
        return pb.Physics(*(np.array([float(x)]) for x in (c, h, d, 1.0, k)))

    def loss(v):
        return -float(log_lik(one(v))[0])

    start = np.array([cand.current[best], cand.heading[best], math.log(cand.diffusivity[best]),
                      math.log(cand.threshold[best])])
    v = minimize(loss, start, method="Nelder-Mead",
                 options={"maxiter": 400, "xatol": 1e-3, "fatol": 1e-3}).x
    return one(v) if loss(v) <= -ll[best] else one(start)
