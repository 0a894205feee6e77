"""The marginal belief's shortcuts give what the plain formulas give: a zero's increment from
``erfc`` equals the mixture of ``logcdf``, the team's update that skips the detection branch
equals every receiver's full update, and the hypotheses' masses from ``rule_out`` are the
normalized belief's."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jax.scipy.stats import norm

from mbmarl.algos import plume_belief as pb
from mbmarl.algos import plume_marginal as pm


def _plume(outlier: float, k: int = 3, c: int = 5) -> pb.Plume:
    phys = pb.draw({"current": (0.05, 0.5), "heading": (-3.0, 3.0), "diffusivity": (0.1, 2.0),
                    "release": (1.0, 1.0), "threshold": (1e-4, 1e-2)}, k)
    cells = np.stack([np.linspace(0, 20, c), np.linspace(0, 10, c), np.zeros(c)])
    return pb.plume(cells, 0.5, phys, 1.0, outlier, 4)


def test_a_zeros_increment_is_the_mixture_of_the_exact_tail():
    """Over log mean concentrations from far below the thresholds (z ~ +30) to far above
    (z ~ -40, where Phi underflows float32): the erfc form is the logcdf mixture to float32's
    precision, and with no background (eps = 0) the exact tail is kept."""
    for eps in (0.05, 0.3):
        m = _plume(eps)
        mu = jnp.asarray(np.linspace(-40.0, 40.0, 3 * 401).reshape(3, 401), jnp.float32)
        z = (m.log_tau[:, None] - mu) / m.sigma
        exact = jnp.logaddexp(math.log1p(-eps) + norm.logcdf(z), math.log(0.5 * eps))
        np.testing.assert_allclose(np.asarray(pm.zero_increment(m, mu)), np.asarray(exact),
                                   atol=3e-7)
    m = _plume(0.0)
    mu = jnp.full((3, 5), 30.0, jnp.float32)  # z below -30: Phi far under float32's range
    got = np.asarray(pm.zero_increment(m, mu))
    np.testing.assert_allclose(got, np.asarray(norm.logcdf(m.log_tau[:, None] - mu)),
                               rtol=1e-6)
    assert (got < -500).all()


def _records(m, ys, seed=0):
    mus = jnp.asarray(np.random.default_rng(seed).normal(-4.0, 3.0, (len(ys), 3, 5)),
                      jnp.float32)
    return pm.records(m, mus, jnp.asarray(ys, jnp.float32))


def test_the_teams_update_equals_every_receivers_full_update():
    """With detections among the fused records, and with zeros only (the skipped branch),
    from fresh statistics and from statistics that hold earlier detections."""
    m = _plume(0.05)
    fused = jax.jit(lambda st, rec, use: pm.update_all(m, st, rec, use))
    each = jax.jit(lambda st, rec, use: jax.vmap(lambda s, u: pm.update(m, s, rec, u))(st, use))
    rng = np.random.default_rng(1)
    fresh = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (3, *a.shape)), pm.empty(3, 5))
    _, held = each(fresh, _records(m, [0.2, 0.0, 0.03], 2), jnp.ones((3, 3), bool))
    assert float(held.weight[0]) == 2.0
    for st in (fresh, held):
        for ys in ([0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.1, 0.02, 0.0]):
            rec = _records(m, ys, int(rng.integers(100)))
            use = jnp.asarray(rng.random((3, 3)) < 0.6).at[0, 0].set(True)
            a, b = fused(st, rec, use), each(st, rec, use)
            for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                            strict=True):
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)


def test_rule_out_gives_the_normalized_belief_and_each_hypothesis_mass():
    from mbmarl.algos.infotaxis import InfotaxisConfig, build_model, rule_out
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.fields import steady_plume

    env = PlumeEnv(steady_plume(extent=(20.0, 20.0, 8.0), spacing=2.0,
                                source=(10.0, 10.0, 4.0)), num_agents=1)
    m = build_model(env, InfotaxisConfig(hypotheses=4, belief_coarsening=2.0))
    k, c = 4, m.cells.shape[1]
    logb = jnp.asarray(np.random.default_rng(0).normal(0, 3, (k, c)), jnp.float32)
    out, mass = rule_out(m, logb, jnp.asarray([10.0, 10.0, 4.0]))
    b = np.exp(np.asarray(out, np.float64))
    assert abs(b.sum() - 1) < 1e-5
    assert (b[:, np.asarray(np.linalg.norm(np.asarray(m.cells).T - [10, 10, 4], axis=1)
                            <= float(env.default_params().detection_range))] == 0).all()
    np.testing.assert_allclose(np.asarray(mass), np.asarray(logsumexp(out, axis=-1)), atol=1e-5)


def test_the_fits_reference_on_a_known_sequence():
    """Readings 0, 0.3, 0.5 at one agent: the reference gives the zero 1/2 (Laplace), the first
    detection 1/3 (one zero seen) and no density (its level is unknown), the second 2/4 times
    the density of its log around the first's, Normal(l1, sigma sqrt 2); the fit is the sum of
    the belief's log predictive less these, per reading; an agent that fused nothing is NaN
    and a report of nothing finite is None."""
    from mbmarl.core.rollout import summarize_report

    m = _plume(0.05)
    f = pm.fit_empty(1)
    preds = [math.log(0.8), math.log(0.1), math.log(0.05)]
    for y, lp in zip((0.0, 0.3, 0.5), preds, strict=True):
        rec = pm.records(m, jnp.zeros((1, 3, 5), jnp.float32), jnp.float32([y]))
        f = pm.fit_update(m, f, rec, jnp.ones((1, 1), bool), jnp.float32([lp]))
    d = math.log(0.5) - math.log(0.3)
    second = math.log(0.5) - d * d / 4 - 0.5 * math.log(4 * math.pi)  # sigma = 1
    ref = math.log(0.5) + math.log(1 / 3) + second
    assert float(f.zeros[0]) == 1 and float(f.hits[0]) == 2
    np.testing.assert_allclose(float(pm.fit_per_reading(f)[0]), (sum(preds) - ref) / 3,
                               rtol=1e-5)
    assert np.isnan(np.asarray(pm.fit_per_reading(pm.fit_empty(2)))).all()
    out = summarize_report({"report_fit": np.array([[np.nan, -1.0], [2.0, 4.0]]),
                            "success": np.ones((2, 2), bool)})
    assert out == {"fit": 5.0 / 3, "fit_below_zero": 1 / 3, "fit_by_trial": [-1.0, 3.0]}
    assert summarize_report({"report_fit": np.full((1, 2), np.nan)})["fit"] is None
