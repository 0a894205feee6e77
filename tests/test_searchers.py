"""Model-based searchers (gradient ascent, random walk) through the compiled rollouts."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mbmarl.algos.gradient import gradient_ascent, random_walk
from mbmarl.algos.registry import GRADIENT
from mbmarl.core.rollout import run_trials, summarize
from mbmarl.envs import PlumeEnv, make_two_region_env
from mbmarl.envs.two_region import TwoRegionConfig
from mbmarl.fields import Field

STEADY_STEPS = 300
TWO_REGION_STEPS = 300


@pytest.fixture(scope="module")
def steady_env(steady_field):
    return PlumeEnv(steady_field, num_agents=1, max_steps=STEADY_STEPS)


@pytest.fixture(scope="module")
def steady_gradient(steady_env):
    env = steady_env
    res = run_trials(env, env.default_params(), gradient_ascent(env.num_actions),
                     jax.random.PRNGKey(0), 100, STEADY_STEPS)
    return res, summarize(res)


def test_gradient_ascent_finds_the_steady_source(steady_gradient):
    res, summary = steady_gradient
    assert summary["trials"] == 100
    assert summary["success_rate"] >= 0.9, summary
    assert summary["successes"] == int(np.asarray(res.success).sum())
    ok = np.asarray(res.success)[:, 0]
    steps = np.asarray(res.steps)[:, 0]
    assert summary["mean_steps"] == pytest.approx(steps[ok].mean())
    assert np.all(steps[~ok] == STEADY_STEPS)  # failures ran to max_steps


def test_random_walk_does_clearly_worse(steady_env, steady_gradient):
    env = steady_env
    res = run_trials(env, env.default_params(), random_walk(env.num_actions),
                     jax.random.PRNGKey(0), 100, STEADY_STEPS)
    rand, grad = summarize(res), steady_gradient[1]
    assert rand["success_rate"] <= 0.5 * grad["success_rate"], (rand, grad)


def test_same_seed_same_results(steady_env, steady_gradient):
    env = steady_env
    ctl = gradient_ascent(env.num_actions)
    again = run_trials(env, env.default_params(), ctl, jax.random.PRNGKey(0), 100, STEADY_STEPS)
    first = steady_gradient[0]
    for a, b in zip(first[:3], again[:3], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = run_trials(env, env.default_params(), ctl, jax.random.PRNGKey(1), 100, STEADY_STEPS)
    assert not np.array_equal(np.asarray(first.steps), np.asarray(other.steps))


@pytest.fixture(scope="module")
def two_region_results():
    out = {}
    for scenario in ("blue", "green"):
        env = make_two_region_env(scenario, max_steps=TWO_REGION_STEPS)
        res = run_trials(env, env.default_params(), gradient_ascent(env.num_actions),
                         jax.random.PRNGKey(0), 40, TWO_REGION_STEPS, True)
        out[scenario] = (env, res, summarize(res))
    return out


def test_two_region_blue_starts_succeed(two_region_results):
    _, _, summary = two_region_results["blue"]
    assert summary["success_rate"] >= 0.9, summary


def test_two_region_green_starts_are_trapped_near_green(two_region_results):
    env, res, summary = two_region_results["green"]
    assert summary["success_rate"] <= 0.2, summary
    cfg = TwoRegionConfig()
    final = np.asarray(res.trajectory)[:, -1, 0, :2] + env.field.lower[:2]
    failed = ~np.asarray(res.success)[:, 0]
    dist = np.linalg.norm(final[failed] - np.asarray(cfg.green), axis=1)
    # the stronger green disc is a plateau the searcher climbs onto and stays on
    assert np.all(dist <= cfg.radius + 2 * cfg.spacing), dist.max()


@pytest.fixture(scope="module")
def two_bumps() -> Field:
    """A 1-D line x = 0..40: a low bump at x = 10, a higher one (the source) at x = 30."""
    x = np.arange(41.0)
    points = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    conc = 0.5 * np.exp(-((x - 10) ** 2) / 8) + np.exp(-((x - 30) ** 2) / 8) + 0.01
    return Field.from_arrays(points, conc, name="two-bumps")


def _bump_trials(fld, start_x):
    env = PlumeEnv(fld, num_agents=1, max_steps=200, start_center=(start_x, 0.0, 0.0),
                   start_radius=2.5)
    assert env.num_actions == 2
    res = run_trials(env, env.default_params(), gradient_ascent(env.num_actions),
                     jax.random.PRNGKey(3), 50, 200, True)
    return env, res


def test_gradient_trapped_at_a_strict_local_maximum(two_bumps):
    c = two_bumps.conc
    assert c[10] > c[9] and c[10] > c[11]  # x = 10 is a strict local maximum
    assert int(np.argmax(c)) == 30
    env, res = _bump_trials(two_bumps, 12.0)
    assert not np.asarray(res.success).any()
    xs = np.asarray(res.trajectory)[..., 0, 0] + two_bumps.lower[0]
    assert xs.max() <= 15.0  # never past its start region plus one probe
    # it climbed to the low bump and stays there (probing one step either side)
    assert np.all(np.abs(xs[:, -20:] - 10.0) <= 1.0)


def test_gradient_climbs_the_higher_bump_from_its_basin(two_bumps):
    _, res = _bump_trials(two_bumps, 24.0)
    assert summarize(res)["success_rate"] == 1.0


def test_summarize_counts_any_agent_and_first_success():
    import jax.numpy as jnp

    from mbmarl.core.rollout import EpisodeResult

    success = jnp.asarray([[True, False], [False, False], [True, True], [False, True]])
    steps = jnp.asarray([[3, 40], [50, 50], [9, 5], [50, 7]], jnp.int32)
    s = summarize(EpisodeResult(success, steps, jnp.zeros((4, 2)), None))
    assert s == {"trials": 4, "successes": 3, "success_rate": 0.75,
                 "mean_steps": pytest.approx((3 + 5 + 7) / 3)}
    per_agent = summarize(EpisodeResult(success, steps, jnp.zeros((4, 2)), None), 50)
    assert per_agent["agent_success_rate"] == 4 / 8
    assert per_agent["agent_success_by_trial"] == [0.5, 0.0, 1.0, 0.5]
    assert per_agent["agent_steps_failures_at_limit"] == (3 + 50 + 50 + 50 + 9 + 5 + 50 + 7) / 8
    none = summarize(EpisodeResult(success & False, steps, jnp.zeros((4, 2)), None))
    assert none["successes"] == 0 and none["mean_steps"] is None


def test_readme_calibration_numbers_hold(default_fld, capsys):
    """The calibration of the default field in docs/worlds.md, pinned (regenerating the field or
    changing the searcher or the evaluation stream must update that page too)."""
    from mbmarl import cli
    from mbmarl.fields.stats import field_stats

    stats = field_stats(default_fld)
    assert round(stats["near_zero_fraction"], 3) == 0.721
    assert stats["local_maxima"] == 6
    assert cli.main(["baseline", GRADIENT, "--trials", "100", "--seed", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["successes"] == 33 and round(out["mean_steps"], 1) == 81.7


def test_a_searchers_option_may_name_its_section_as_run_s_do():
    """``mbmarl baseline infotaxis --set infotaxis.threshold=0.5`` (as ``mbmarl run`` spells
    it) sets what ``--set threshold=0.5`` sets; an unknown one is still refused."""
    from mbmarl.algos import registry
    from mbmarl.algos.registry import INFOTAXIS
    from mbmarl.pipeline.searchers import searcher_section
    from mbmarl.support.errors import InputError

    algo = registry.get(INFOTAXIS)
    short = searcher_section(algo, ["threshold=0.5", "hypotheses=27"])
    long = searcher_section(algo, [f"{INFOTAXIS}.threshold=0.5", f"{INFOTAXIS}.hypotheses=27"])
    assert long == short and long.threshold == 0.5 and long.hypotheses == 27
    with pytest.raises(InputError, match="unknown option"):
        searcher_section(algo, [f"{INFOTAXIS}.no_such=1"])
    with pytest.raises(InputError, match="threshold"):
        searcher_section(algo, [f"{INFOTAXIS}.threshold=0"])
