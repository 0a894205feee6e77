"""Infotaxis: it finds the source where its model is exact, its beliefs stay distributions,
p = 1 makes the cooperative searchers independent, and bad physics is refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.infotaxis import (
    InfotaxisConfig,
    _say_defaults,
    build_model,
    infotaxis_controller,
)
from mbmarl.algos.registry import INFOTAXIS
from mbmarl.envs.plume import PlumeEnv
from mbmarl.rollout import run_trials


@pytest.fixture(scope="module")
def steady_env(steady_field):
    return PlumeEnv(steady_field, num_agents=1, max_steps=300)


def test_single_agent_finds_the_steady_source_from_random_starts(steady_env):
    m = build_model(steady_env)  # the field's own physics, belief on the field's points
    res = run_trials(steady_env, steady_env.default_params(), infotaxis_controller(m, 0.5),
                     jax.random.PRNGKey(0), 40, 300)
    assert float(np.asarray(res.success).mean()) >= 0.95


def _fly(env, ctl, key, steps):
    """Step the environment with ``ctl`` by hand: observations, actions, controller states."""
    params = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(11), params)
    cs = ctl.init(key, obs)
    act = jax.jit(ctl.act)
    step = jax.jit(lambda k, s, a: env.step(k, s, a, params))
    out = []
    for t in range(steps):
        k_act, k_env = jax.random.split(jax.random.fold_in(key, t))
        a, cs = act(k_act, cs, obs)
        out.append((obs, a, cs))
        obs, state, *_ = step(k_env, state, a)
    return out


def test_beliefs_are_distributions_after_every_update(small_field):
    env = PlumeEnv(small_field, num_agents=3, max_steps=40)
    ctl = infotaxis_controller(build_model(env), 0.3)
    for _, _, cs in _fly(env, ctl, jax.random.PRNGKey(1), 12):
        b = np.exp(np.asarray(cs.logb, np.float64))
        assert np.all(np.isfinite(b)) and np.all(b >= 0)
        np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-4)


def test_p1_cooperation_is_independent_searchers(small_field):
    env = PlumeEnv(small_field, num_agents=3, max_steps=40)
    m = build_model(env)
    together = _fly(env, infotaxis_controller(m, 1.0), jax.random.PRNGKey(2), 15)
    alone = infotaxis_controller(m, 1.0)
    for j in range(3):
        cs = alone.init(jax.random.PRNGKey(0), together[0][0][j : j + 1])
        for obs, a, cs_all in together:
            mine, cs = alone.act(jax.random.PRNGKey(5), cs, obs[j : j + 1])
            np.testing.assert_allclose(np.asarray(cs.logb[0]), np.asarray(cs_all.logb[j]),
                                       atol=1e-5)
            assert int(mine[0]) == int(a[j])


def test_p0_shares_every_reading(small_field):
    env = PlumeEnv(small_field, num_agents=3, max_steps=40)
    ctl = infotaxis_controller(build_model(env), 0.0)
    obs, _, cs = _fly(env, ctl, jax.random.PRNGKey(3), 6)[-1]
    heard = np.asarray(cs.heard)
    # every agent has fused every sender's latest reading
    np.testing.assert_array_equal(heard, np.broadcast_to(np.asarray(obs[:, :3]), heard.shape))


@pytest.mark.parametrize("opt, needle", [
    ("diffusivity=-1", "diffusivity"),
    ("current=.nan", "finite"),
    ("belief_spacing=0.001", "too large"),
    ("bins=0", "bins"),
])
def test_bad_physics_or_belief_is_one_line_exit_2(opt, needle, capsys):
    assert cli.main(["baseline", INFOTAXIS, "--trials", "2", "--set", opt]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_a_field_without_knobs_uses_the_defaults_and_says_so(make_grid_field, capsys):
    fld = make_grid_field((6, 6, 2), conc=lambda i, j, k: np.exp(-((i - 3) ** 2 + j**2)))
    env = PlumeEnv(fld, num_agents=1, max_steps=10)
    _say_defaults.cache_clear()  # it says so once per field name
    m = build_model(env, InfotaxisConfig())
    assert "no plume knobs" in capsys.readouterr().err
    assert float(m.diffusivity) == 1.0 and m.cells.shape == (3, 6 * 6 * 2)
    given = build_model(env, InfotaxisConfig(current=0.2, heading=0.0, diffusivity=0.5,
                                             threshold=0.01))
    assert float(given.current) == pytest.approx(0.2)
    assert float(jnp.exp(given.log_tau)) == pytest.approx(0.01)
    # a belief coarsened by 2 spacings is the grid of twice the spacing in metres: 3 x 3 x 1
    coarse = build_model(env, InfotaxisConfig(belief_coarsening=2.0)).cells
    np.testing.assert_array_equal(
        coarse, build_model(env, InfotaxisConfig(belief_spacing=2 * fld.spacing)).cells)
    assert coarse.shape == (3, 3 * 3 * 1)


def test_it_runs_inside_the_compiled_evaluation_of_a_run(small_field):
    """The pipeline builds controllers inside jit (the environment's params are traced)."""
    from mbmarl.algos import registry
    from mbmarl.pipeline import phases

    env = PlumeEnv(small_field, num_agents=2, max_steps=20)
    algo = registry.get(INFOTAXIS)
    inputs = {"comm_loss": jnp.array([0.5, 0.5])}
    factory = phases.ControllerFactory(algo.name, InfotaxisConfig(), env)
    trees = {"params": None, "inputs": inputs, "index": jnp.arange(2)}
    m = phases.episodes_of(env, (factory, trees), [0, 1], 3, "evaluate")
    assert np.asarray(m["success"]).shape == (2, 3, 2)


def test_a_recorded_search_keeps_its_final_beliefs_for_the_plot(steady_env, tmp_path,
                                                                monkeypatch):
    """The final belief (what ``baseline infotaxis --plot`` draws) is a distribution, and
    where the search succeeded its peak lies at the source."""
    m = build_model(steady_env)
    res = run_trials(steady_env, steady_env.default_params(), infotaxis_controller(m, 0.5),
                     jax.random.PRNGKey(1), 3, 300, True)
    logb = np.asarray(res.metrics["controller_state"].logb)  # [trials, agents, cells]
    assert logb.shape == (3, 1, m.cells.shape[1])
    np.testing.assert_allclose(np.exp(logb).sum(-1), 1.0, atol=1e-4)
    fld = steady_env.field
    peak = np.asarray(m.cells).T[logb[:, 0].argmax(-1)] + fld.lower
    ok = np.asarray(res.success)[:, 0]
    assert ok.any()
    gap = np.linalg.norm(peak[ok] - fld.source, axis=-1)
    assert np.all(gap <= 3 * fld.spacing), gap
    from mbmarl import plots

    drawn = {}
    real = plots.plot_trajectories
    monkeypatch.setattr(plots, "plot_trajectories",
                        lambda *a, **kw: drawn.update(kw) or real(*a, **kw))
    out = tmp_path / "paths.png"
    assert cli.main(["baseline", INFOTAXIS, "--trials", "1", "--max-steps", "5",
                     "--set", "belief_coarsening=4", "--plot", str(out)]) == 0
    assert out.stat().st_size > 0
    cells, probs, _ = drawn["belief"]
    assert cells.shape == (probs.shape[0], 3) and np.isclose(probs.sum(), 1.0)
