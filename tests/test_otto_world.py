"""OTTO's source-tracking world (mbmarl.envs.source_tracking) and infotaxis in it
(mbmarl.algos.tracking_infotaxis): known answers on tiny cases, seeds, bad input."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import k0

from mbmarl import cli
from mbmarl.algos import registry
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.core.loop import phase_key
from mbmarl.core.rollout import run_trials
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.envs.source_tracking import SourceTrackingEnv
from mbmarl.support.errors import InputError


@pytest.fixture(scope="module")
def small():  # 2-D, a 9 x 9 grid: compiles in seconds
    return SourceTrackingEnv(1, ndim=2, lambda_over_dx=2.0, R_dt=2.0, Ngrid=9, max_steps=60)


def test_otto_defaults_of_the_2d_world():
    env = make_env(env_spec("source-tracking", agents=1))
    # OTTO's autoset for lambda/dx 2, R dt 2 (its SourceTracking gives the same: 37, 4, 1283)
    assert (env.Ngrid, env.Nhits, env.stop_t, env.num_actions) == (37, 4, 1283, 4)
    assert env.mu0_Poisson == pytest.approx(2.0 * k0(1.0) / math.log(4.0), rel=1e-12)


@pytest.mark.parametrize("ndim,mu", [
    (1, lambda d, lam, r: r * math.exp(-1) / (1 - 1 / (2 * lam)) * math.exp(1 - d / lam)),
    (2, lambda d, lam, r: r * k0(d / lam) / math.log(2 * lam)),
    (3, lambda d, lam, r: r / (2 * lam) * math.exp(-1) * lam / d * math.exp(1 - d / lam)),
])
def test_hit_rate_at_a_known_distance_is_the_closed_form(ndim, mu):
    lam, r = 2.0, 2.0
    env = SourceTrackingEnv(1, ndim=ndim, lambda_over_dx=lam, R_dt=r, Ngrid=9, Nhits=6)
    table, _ = env.tables
    centre = (env.Ngrid - 1,) * ndim
    for d in (1, 2, 3):
        at = (centre[0] + d, *centre[1:])
        m = mu(d, lam, r)
        probs = table[(slice(None), *at)]
        np.testing.assert_allclose(probs[:3], [math.exp(-m) * m**h / math.factorial(h)
                                               for h in range(3)], rtol=1e-10)
        assert probs.sum() == pytest.approx(1.0)
    assert table[(slice(None), *centre)].sum() == 0.0  # on the source: no hit drawn
    # the hits the world draws at distance 2 have that law's mean (capped at Nhits - 1)
    pos = jnp.zeros((20000, ndim), jnp.int32)
    src = pos.at[:, 0].set(2)
    hits = env._draw_hits(jax.random.PRNGKey(0), env.default_params().hit_table, pos, src)
    expect = (np.arange(env.Nhits) * table[(slice(None), centre[0] + 2, *centre[1:])]).sum()
    assert float(hits.mean()) == pytest.approx(expect, abs=0.03)


def test_belief_after_a_hit_and_after_none_at_a_known_place(small):
    m = T.build_model(small)
    x = jnp.array([4, 4], jnp.int32)
    cells = np.stack(np.meshgrid(np.arange(9), np.arange(9), indexing="ij"), -1)
    d = np.linalg.norm(cells - 4, axis=-1)
    mu = 2.0 * k0(np.where(d == 0, 1, d) / 2.0) / math.log(4.0)
    fuse = jax.jit(lambda h: T.update(m, T.initial_belief(m), x, h))  # one compile, not per op
    for h, lik in ((0, np.exp(-mu)), (1, mu * np.exp(-mu))):
        b = np.asarray(fuse(jnp.int32(h)), float)
        want = np.where(d == 0, 0.0, lik)
        np.testing.assert_allclose(b, want / want.sum(), rtol=2e-5, atol=1e-9)
    # a hit pulls the belief in, none pushes it out
    b0, b1 = np.asarray(fuse(jnp.int32(0))), np.asarray(fuse(jnp.int32(2)))
    assert b1[4, 5] > b0[4, 5] and b1[0, 0] < b0[0, 0]


def test_the_source_is_never_at_the_start_and_the_first_hit_is_at_least_one(small):
    keys = jax.random.split(jax.random.PRNGKey(3), 400)
    _, states = jax.jit(jax.vmap(small.reset, in_axes=(0, None)))(keys, small.default_params())
    src = np.asarray(states.agent.source[:, 0])
    assert not np.any(np.all(src == 4, axis=-1))
    assert np.all(np.asarray(states.agent.hit[:, 0]) >= 1)
    assert len({tuple(s) for s in src}) > 20  # drawn, not fixed
    _, p0 = small.tables
    assert p0[0] == 0.0 and p0.sum() == pytest.approx(1.0)


def test_obvious_moves_and_otto_tie_rule(small):
    m = T.build_model(small)
    choose = jax.jit(lambda b, x: T.choose(m, b, x))  # one compile, not one per op
    x = jnp.array([4, 4], jnp.int32)
    b = jnp.zeros((9, 9)).at[5, 4].set(1.0)  # surely one step along +x
    assert int(choose(b, x)) == 1
    b = jnp.zeros((9, 9)).at[3, 4].set(0.5).at[5, 4].set(0.5)  # -x and +x alike: the first
    assert int(choose(b, x)) == 0
    edge = jnp.array([0, 4], jnp.int32)  # -x leaves the grid: never taken
    scores = jax.jit(lambda x: T.move_scores(m, T.initial_belief(m), x))
    assert np.isinf(np.asarray(scores(edge))[0])


def test_entropy_of_a_settled_belief_keeps_its_digits():
    rest = 1e-6  # spread over the 80 other cells, each above OTTO's 1e-10
    p = jnp.full((9, 9), rest / 80).at[2, 2].set(1.0 - rest)
    q = rest / 80
    exact = -80 * q * math.log2(q) - (1 - rest) * math.log2(1 - rest)
    assert float(T.entropy_bits(p, (-2, -1))) == pytest.approx(exact, rel=1e-4)


def test_same_seed_same_episodes_and_agents_stuck_fail(small):
    ctl = T.tracking_controller(T.build_model(small))
    run = lambda s: run_trials(small, small.default_params(), ctl, phase_key(s, "evaluate"),  # noqa: E731
                               6, small.max_steps, True, True)
    a, b, c = run(0), run(0), run(1)
    np.testing.assert_array_equal(np.asarray(a.trajectory), np.asarray(b.trajectory))
    assert not np.array_equal(np.asarray(a.trajectory), np.asarray(c.trajectory))
    assert np.asarray(a.success).all()
    # back and forth: the tenth step is the ninth return in a row (OTTO: more than 8), a failure
    p, step = small.default_params(), jax.jit(small.step)
    _, s = jax.jit(small.reset)(jax.random.PRNGKey(0), p)
    s = s._replace(agent=s.agent._replace(source=jnp.array([[0, 0]], jnp.int32)))
    for t in range(1, 11):
        _, s, _, done, info = step(jax.random.PRNGKey(t), s, jnp.array([t % 2]), p)
        assert bool(done[0]) == (t == 10)
    assert bool(info["failed"][0]) and not bool(info["success"][0])


def test_otto_protocol_and_the_drawn_world_agree_on_a_tiny_case():
    env = SourceTrackingEnv(1, ndim=1, lambda_over_dx=1.0, R_dt=1.0, max_steps=68)
    bayes = T.bayes_episodes(env, None, jax.random.PRNGKey(0), 300)
    assert not bool(bayes.failed.any()) and float(bayes.p_not_found.max()) < 1e-6
    ctl = T.tracking_controller(T.build_model(env))
    world = run_trials(env, env.default_params(), ctl, phase_key(0, "evaluate"), 300,
                       env.max_steps, False, True)
    steps = np.asarray(world.steps)[:, 0][np.asarray(world.success)[:, 0]]
    arrival = np.asarray(bayes.arrival)
    gap = abs(steps.mean() - arrival.mean())
    se = math.hypot(steps.std() / math.sqrt(len(steps)), arrival.std() / math.sqrt(300))
    assert gap < 3 * se, (steps.mean(), arrival.mean(), se)


@pytest.mark.parametrize("kwargs", [
    {"lambda_over_dx": float("nan")}, {"lambda_over_dx": 0.5}, {"R_dt": 0.0},
    {"R_dt": float("inf")}, {"R_dt": -1.0},
])
def test_impossible_physics_is_one_line(kwargs):
    for make in (lambda: env_spec("source-tracking", **kwargs),
                 lambda: SourceTrackingEnv(1, **kwargs)):
        with pytest.raises(InputError) as err:
            make()
        assert "\n" not in str(err.value) and next(iter(kwargs)) in str(err.value)


def test_bad_grid_and_physics_on_other_worlds_are_refused():
    for kw in ({"Ngrid": 2}, {"Nhits": 1}, {"ndim": 4}, {"norm": "taxicab"}):
        with pytest.raises(InputError):
            SourceTrackingEnv(1, **kw)
    with pytest.raises(InputError, match="source-tracking worlds only"):
        env_spec("plume", lambda_over_dx=2.0)
    spec = env_spec("source-tracking", lambda_over_dx=3.0, R_dt=1.0)
    assert make_env(spec.to_dict()).lambda_over_dx == 3.0  # recorded and rebuilt


@pytest.mark.parametrize("extra", [
    ["--set", "tie_tolerance=nan"], ["--set", "space_aware=maybe"], ["--field", "x.csv"],
    ["--video", "x.gif"],
])
def test_cli_bad_input_is_one_line_and_exit_2(extra, capsys):
    rc = cli.main(["baseline", registry.TRACKING_INFOTAXIS, "--env", "source-tracking-1d",
                   "--trials", "2", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1


def test_cli_runs_both_searchers_and_refuses_the_wrong_world(capsys):
    for opt in ("space_aware=false", "space_aware=true"):
        rc = cli.main(["baseline", registry.TRACKING_INFOTAXIS, "--env", "source-tracking-1d",
                       "--trials", "3", "--max-steps", "132", "--set", opt, "--json"])
        out = json.loads(capsys.readouterr().out)
        assert rc == 0 and out["successes"] == 3
    assert cli.main(["baseline", registry.INFOTAXIS, "--env", "source-tracking-1d"]) == 2
    assert cli.main(["baseline", registry.TRACKING_INFOTAXIS, "--env", "grid"]) == 2
    assert "hits" in capsys.readouterr().err


def test_the_cli_sets_otto_s_physics_and_refuses_it_elsewhere(tmp_path, capsys):
    from hostile import refused

    def mean(*physics):
        argv = ["baseline", registry.TRACKING_INFOTAXIS, "--env", "source-tracking-1d",
                "--trials", "4", "--max-steps", "132", *physics, "--json"]
        assert cli.main(argv) == 0
        return json.loads(capsys.readouterr().out)["mean_steps"]

    assert mean("--lambda-over-dx", "2", "--R-dt", "2") == mean()  # OTTO's defaults
    assert mean("--lambda-over-dx", "1", "--R-dt", "1") != mean()
    refused(["baseline", registry.GRADIENT, "--lambda-over-dx", "1", "--trials", "1"], tmp_path,
            capsys, "apply to the source-tracking worlds only")
    refused(["baseline", registry.TRACKING_INFOTAXIS, "--env", "source-tracking", "--R-dt",
             "nan"], tmp_path, capsys, "R_dt must be a finite number")
