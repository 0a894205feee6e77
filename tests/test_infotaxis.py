"""Infotaxis: it finds the source where its model is exact, its joint belief concentrates on
the true source and the true plume, a repeated position adds nothing, its beliefs stay
distributions, p = 1 makes the cooperative searchers independent and p = 0 shares every
record, the oracle's knobs are read only when named, and bad physics or priors are refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos import plume_belief as pb
from mbmarl.algos.infotaxis import (
    InfotaxisConfig,
    _say_defaults,
    build_model,
    fresh_records,
    infotaxis_controller,
    source_belief,
)
from mbmarl.algos.registry import INFOTAXIS
from mbmarl.core.inputs import RunInputs
from mbmarl.core.rollout import run_trials
from mbmarl.envs.plume import PlumeEnv


@pytest.fixture(autouse=True, scope="module")
def _optimized_xla():
    """These searches run for hundreds of steps per trial: run time outweighs compile time here,
    unlike the rest of the suite (conftest.py turns XLA's optimizations off)."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture(scope="module")
def steady_env(steady_field):
    return PlumeEnv(steady_field, num_agents=1, max_steps=300)


ORACLE = InfotaxisConfig(model="known", belief_coarsening=1.0)  # the field's own physics
SMALL = InfotaxisConfig(hypotheses=4, belief_coarsening=1.0)  # small enough for a test


@pytest.mark.slow  # a full-resolution search, 1000 steps: about a minute
def test_single_agent_finds_the_steady_source_from_random_starts(steady_env):
    m = build_model(steady_env, ORACLE)  # belief on the field's points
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
    ctl = infotaxis_controller(build_model(env, SMALL), 0.3)
    for _, _, cs in _fly(env, ctl, jax.random.PRNGKey(1), 12):
        b = np.exp(np.asarray(cs.logb, np.float64))  # [agents, K, C]
        assert b.shape[1] == 4 and np.all(np.isfinite(b)) and np.all(b >= 0)
        np.testing.assert_allclose(b.sum(axis=(1, 2)), 1.0, atol=1e-4)


@pytest.mark.slow  # searches at p 1 and alone, compared: about half a minute on a fresh clone
def test_p1_cooperation_is_independent_searchers(small_field):
    env = PlumeEnv(small_field, num_agents=3, max_steps=40)
    m = build_model(env, SMALL)
    together = _fly(env, infotaxis_controller(m, 1.0), jax.random.PRNGKey(2), 15)
    alone = infotaxis_controller(m, 1.0)
    for j in range(3):
        cs = alone.init(jax.random.PRNGKey(0), together[0][0][j : j + 1])
        for obs, a, cs_all in together:
            mine, cs = alone.act(jax.random.PRNGKey(5), cs, obs[j : j + 1])
            # the same records, summed in another order (float32): equal to rounding where
            # a cell holds anything (below e^-40 the rounding of a sum of large terms shows)
            np.testing.assert_allclose(np.maximum(np.asarray(cs.logb[0]), -30),
                                       np.maximum(np.asarray(cs_all.logb[j]), -30),
                                       rtol=1e-4, atol=1e-5)
            assert int(mine[0]) == int(a[j])


def test_p0_shares_every_reading(small_field):
    env = PlumeEnv(small_field, num_agents=3, max_steps=40)
    ctl = infotaxis_controller(build_model(env, SMALL), 0.0)
    flight = _fly(env, ctl, jax.random.PRNGKey(3), 6)
    visited = np.asarray(flight[-1][2].visited)
    # every agent has fused every sender's reading at every place it has been, and the same
    # records make the same belief in every agent (the update commutes)
    from mbmarl.envs.plume import snap

    for obs, _, _ in flight:
        idx = np.asarray(snap(env.default_params(), obs[:, :3]))
        assert visited[:, idx].all()
    assert visited.sum(1).min() == visited.sum(1).max()


@pytest.mark.parametrize("opt, needle", [
    ("diffusivity=-1", "diffusivity"),
    ("current=.nan", "finite"),
    ("belief_spacing=0.001", "too large"),
    ("bins=0", "bins"),
    ("on_misfit=follow", "on_misfit"),
    ("misfit_after=0", "misfit_after"),
])
def test_bad_physics_or_belief_is_one_line_exit_2(opt, needle, capsys):
    assert cli.main(["baseline", INFOTAXIS, "--trials", "2", "--set", opt]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_a_field_without_knobs_uses_the_defaults_and_says_so(make_grid_field, capsys):
    fld = make_grid_field((6, 6, 2), conc=lambda i, j, k: np.exp(-((i - 3) ** 2 + j**2)))
    env = PlumeEnv(fld, num_agents=1, max_steps=10)
    _say_defaults.cache_clear()  # it says so once per field name
    m = build_model(env, ORACLE)
    assert "no plume knobs" in capsys.readouterr().err
    assert float(m.plume.decay[0]) == pytest.approx(0.1 / 2) and m.cells.shape == (3, 6 * 6 * 2)
    given = build_model(env, InfotaxisConfig(model="known", belief_coarsening=1.0, current=0.2,
                                             heading=0.0, diffusivity=0.5, threshold=0.01))
    assert float(given.plume.decay[0]) == pytest.approx(0.2 / 1.0)
    assert float(jnp.exp(given.plume.log_tau[0])) == pytest.approx(0.01)
    assert capsys.readouterr().err == ""  # every knob given: no defaults to announce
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
    inputs = RunInputs(comm_loss=jnp.array([0.5, 0.5]))
    factory = phases.ControllerFactory(algo.name, InfotaxisConfig(), env)
    trees = {"params": None, "inputs": inputs, "index": jnp.arange(2)}
    m = phases.episodes_of(env, (factory, trees), [0, 1], 3, "evaluate")
    assert np.asarray(m["success"]).shape == (2, 3, 2)


@pytest.mark.slow  # a recorded full-resolution search and its plot: half a minute or more
def test_a_recorded_search_keeps_its_final_beliefs_for_the_plot(steady_env, tmp_path,
                                                                monkeypatch):
    """The final belief (what ``baseline infotaxis --plot`` draws) is a distribution, and
    where the search succeeded its peak lies at the source."""
    m = build_model(steady_env, ORACLE)
    res = run_trials(steady_env, steady_env.default_params(), infotaxis_controller(m, 0.5),
                     jax.random.PRNGKey(1), 3, 300, True)
    logb = np.asarray(source_belief(res.metrics["controller_state"].logb))
    assert logb.shape == (3, 1, m.cells.shape[1])  # [trials, agents, cells]
    np.testing.assert_allclose(np.exp(logb).sum(-1), 1.0, atol=1e-4)
    fld = steady_env.field
    peak = np.asarray(m.cells).T[logb[:, 0].argmax(-1)] + fld.lower
    ok = np.asarray(res.success)[:, 0]
    assert ok.any()
    gap = np.linalg.norm(peak[ok] - fld.source, axis=-1)
    assert np.all(gap <= 4 * fld.spacing), gap  # the detection range (2) and two cells
    from mbmarl.reporting import plots

    drawn = {}
    real = plots.plot_trajectories
    monkeypatch.setattr(plots, "plot_trajectories",
                        lambda *a, **kw: drawn.update(kw) or real(*a, **kw))
    from mbmarl.reporting import replay

    shown = {}
    real_frames = replay.replay_frames
    monkeypatch.setattr(replay, "replay_frames",
                        lambda *a, **kw: shown.update(views=a[4]) or real_frames(*a, **kw))
    out, video = tmp_path / "paths.png", tmp_path / "search.gif"
    assert cli.main(["baseline", INFOTAXIS, "--trials", "1", "--max-steps", "5",
                     "--set", "belief_coarsening=4", "--set", "hypotheses=2",
                     "--plot", str(out), "--video", str(video)]) == 0
    assert out.stat().st_size > 0
    cells, probs, _ = drawn["belief"]
    assert cells.shape == (probs.shape[0], 3) and np.isclose(probs.sum(), 1.0)
    # the replay: the first agent's belief over the source after each of the 5 steps
    views = np.asarray(shown["views"]["belief"])
    assert views.shape == (5, probs.shape[0])
    assert np.asarray(shown["views"]["received"]).shape == (5, 1, 1)
    np.testing.assert_allclose(views.sum(-1), 1.0, atol=1e-4)
    from PIL import Image

    with Image.open(video) as gif:  # a frame a step from the reset on
        assert gif.n_frames == 6


def _with_physics(m, phys):
    """``m`` with the hypotheses ``phys`` instead of those drawn from the prior."""
    cfg = InfotaxisConfig()
    r_min = float(m.plume.r_min)
    return m._replace(plume=pb.plume(np.asarray(m.cells), r_min, phys, cfg.sigma, cfg.outlier,
                                     cfg.bins))


def test_the_joint_belief_finds_the_true_source_and_the_true_plume(make_grid_field):
    """Readings made by one of five hypotheses' plumes (a flat 15 x 15 field, source known
    only to the test): the posterior puts most of its mass on that hypothesis and on the
    cells around the source."""
    true = 2
    phys = pb.Physics(current=np.array([0.0, 0.05, 0.1, 0.2, 0.1]),
                      heading=np.array([0.0, 0.0, 0.5, 0.0, -2.0]),
                      diffusivity=np.full(5, 0.25), release=np.ones(5),
                      threshold=np.full(5, 1e-3))
    fld = make_grid_field((15, 15, 1), spacing=1.0, conc=lambda i, j, k: i + j + 1.0)
    env = PlumeEnv(fld, num_agents=1, max_steps=10)
    m = _with_physics(build_model(env, ORACLE), phys)
    source = np.array([4.0, 7.0, 0.0])
    cells = np.asarray(m.cells).T
    at_source = pb.plume(source[:, None], float(m.plume.r_min), phys, 1.0, 0.05, 4)
    conc = np.array([float(jnp.exp(pb.log_mean_conc(at_source, jnp.asarray(c))[true, 0]))
                     for c in cells])  # the true plume's reading at every cell
    conc = np.where(conc >= 1e-3, conc, 0.0)
    logb = jnp.full((5, cells.shape[0]), -np.log(5 * cells.shape[0]))
    rng = np.random.default_rng(0)
    for c in rng.choice(cells.shape[0], 40, replace=False):
        logb = logb + pb.log_likelihood(m.plume, jnp.asarray(cells[c], jnp.float32),
                                        jnp.float32(conc[c]))
    post = np.exp(np.asarray(logb - jax.scipy.special.logsumexp(logb), np.float64))
    assert post.sum(1).argmax() == true and post.sum(1)[true] > 0.9
    near = np.linalg.norm(cells - source, axis=1) <= 1.5
    assert post.sum(0)[near].sum() > 0.9


@pytest.mark.slow  # two compiled searches compared: about 30 s
def test_a_repeated_position_adds_nothing(small_field):
    """A -> B -> A: the second reading at A is not fused again (nor is the same reading
    heard from a second agent on the same point)."""
    env = PlumeEnv(small_field, num_agents=1, max_steps=10)
    ctl = infotaxis_controller(build_model(env, SMALL), 0.5)
    pts = np.asarray(env.default_params().points)
    a, b = pts[100], pts[101]
    conc = np.asarray(small_field.conc)

    def obs(i, x):
        return jnp.asarray([[*x, conc[i]]], jnp.float32)

    key = jax.random.PRNGKey(0)
    cs = ctl.init(key, obs(100, a))
    _, cs = ctl.act(key, cs, obs(100, a))
    _, cs = ctl.act(key, cs, obs(101, b))
    _, again = ctl.act(key, cs, obs(100, a))
    np.testing.assert_allclose(np.asarray(again.logb), np.asarray(cs.logb), atol=1e-6)
    # two senders on one point, one receiver that has neither: one record fused
    arrived = jnp.ones((2, 2), bool)
    use = fresh_records(arrived, jnp.array([7, 7]), jnp.zeros((2, 10), bool))
    assert np.asarray(use).sum(1).tolist() == [1, 1]
    # a point already fused is not fused again, whoever sends it
    seen = jnp.zeros((2, 10), bool).at[0, 7].set(True)
    assert np.asarray(fresh_records(arrived, jnp.array([7, 3]), seen)).tolist() == [
        [False, True], [True, True]]


def test_one_surprising_reading_cannot_rule_out_a_cell(small_field):
    """The outlier mixture bounds what one reading takes from any cell; without it (outlier
    0) a detection far from where a hypothesis puts the plume is a verdict."""
    env = PlumeEnv(small_field, num_agents=1, max_steps=10)
    x, y = jnp.asarray([0.0, 0.0, 0.0]), jnp.float32(0.9)  # a strong reading at a corner
    robust = build_model(env, InfotaxisConfig(model="known"))
    brittle = build_model(env, InfotaxisConfig(model="known", outlier=0.0))
    spread = lambda m: float(np.ptp(np.asarray(pb.log_likelihood(m.plume, x, y))))  # noqa: E731
    # at most log(max density / (eps x background)) ~ 4.7 nats with eps 0.05; 16 without
    assert spread(robust) < 5 and spread(brittle) > 12


def test_the_oracle_reads_the_generators_knobs_only_when_named(small_field):
    """Two fields that differ only in the knobs their metadata carries: the inferred model
    is the same on both (it never reads them); the oracle's differs."""
    import dataclasses

    other = dataclasses.replace(small_field, meta={**small_field.meta, "current": 0.5})
    m = [build_model(PlumeEnv(f, num_agents=1, max_steps=5), c)
         for c in (SMALL, ORACLE) for f in (small_field, other)]
    np.testing.assert_array_equal(np.asarray(m[0].plume.decay), np.asarray(m[1].plume.decay))
    assert float(m[2].plume.decay[0]) != float(m[3].plume.decay[0])
    assert m[0].plume.decay.shape == (4,) and m[2].plume.decay.shape == (1,)
    # a knob the user gives is held fixed in every hypothesis
    fixed = build_model(PlumeEnv(small_field, num_agents=1, max_steps=5),
                        InfotaxisConfig(hypotheses=6, heading=0.3))
    np.testing.assert_allclose(np.asarray(fixed.plume.wind[:, 0]), np.cos(0.3), atol=1e-6)


def test_hypotheses_spread_over_the_prior_box_deterministically():
    prior = InfotaxisConfig(prior_current=(0.0, 0.2)).prior()
    a, b = pb.draw(prior, 27), pb.draw(prior, 27)
    np.testing.assert_array_equal(a.current, b.current)
    assert a.current.min() >= 0 and a.current.max() <= 0.2
    assert len(np.unique(np.round(a.heading, 6))) == 27  # every knob stratified
    lo, hi = prior["diffusivity"]
    assert lo <= a.diffusivity.min() and a.diffusivity.max() <= hi
    centre = pb.draw(prior, 1)
    assert float(centre.diffusivity[0]) == pytest.approx(np.sqrt(lo * hi))


@pytest.mark.parametrize("opt, needle", [
    ("prior_current=[0.3, 0.1]", "excludes every hypothesis"),
    ("prior_current=[0.1]", "takes 2 values"),
    ("prior_diffusivity=[-1, 2]", "positive"),
    ("prior_release=[.nan, 2]", "finite"),
    ("hypotheses=0", "hypotheses"),
    ("hypotheses=2000", "too large"),
    ("model=truth", "model"),
    ("threshold=0", "threshold"),
    ("threshold=-0.5", "threshold"),
    ("prior_contrast=[0.1, 0.01]", "excludes every hypothesis"),
    ("prior_contrast=[0.01, 2]", "below 1 (the release)"),
    ("prior_threshold=[0.025, 2.5]", "sensor's units"),
    ("amplitude=log", "amplitude"),
    ("model=fitted --set amplitude=prior", "marginal"),
])
def test_bad_priors_are_one_line_exit_2(opt, needle, capsys, tmp_path):
    out = tmp_path / "paths.png"
    sets = [x for o in opt.split(" --set ") for x in ("--set", o)]
    assert cli.main(["baseline", INFOTAXIS, "--trials", "2", *sets, "--plot", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_planning_on_the_most_probable_hypotheses_is_exact_when_they_hold_the_mass(small_field):
    """Where the posterior has left every other hypothesis with nothing, planning on the one
    that holds the mass chooses what planning on all of them does, from every start."""
    from mbmarl.algos.infotaxis import choose_move

    env = PlumeEnv(small_field, num_agents=1, max_steps=5)
    full = build_model(env, SMALL)
    one = full._replace(plan=1)
    c = full.cells.shape[1]
    rng = np.random.default_rng(0)
    pts = np.asarray(env.default_params().points)
    visited = jnp.zeros(pts.shape[0], bool)
    for i in rng.choice(len(pts), 12, replace=False):
        logb = jnp.full((4, c), -1e30).at[2].set(jnp.asarray(rng.normal(size=c)) - np.log(c))
        logb = logb - jax.scipy.special.logsumexp(logb)
        x = jnp.asarray(pts[i])
        args = (jax.random.PRNGKey(0), logb, x, visited, True)
        assert int(choose_move(one, *args)) == int(choose_move(full, *args))


# ---- readings in any unit, coordinates in any frame (issue 34) ---------------------------

TINY = InfotaxisConfig(hypotheses=3, belief_coarsening=2.0)  # the default, marginal model


def _searches(env, cfg, params_list, trials=3, steps=25, p=0.5):
    """One compiled search, flown on each of ``params_list`` (same starts): the recorded
    paths, successes and steps."""
    ctl = infotaxis_controller(build_model(env, cfg), p, cfg.space_aware)
    fly = jax.jit(lambda prm: run_trials(env, prm, ctl, jax.random.PRNGKey(4), trials, steps,
                                         True))
    return [fly(prm) for prm in params_list]


def test_readings_in_any_unit_give_the_same_search(small_field):
    """The release is integrated out: every concentration x 10^k (k = -3, 0, 3, 6) gives the
    same search. Exactly the same in exact arithmetic; in float32 the log readings round
    differently, which may flip a near-tie between two moves late in a trial, so: the same
    first 10 steps in every trial, the same whole path in most, the same successes. The model
    before issue 34 (``amplitude = prior``) reads readings x 1000 as a plume near its source
    everywhere and searches elsewhere."""
    env = PlumeEnv(small_field, num_agents=2, max_steps=25)
    base = env.default_params()
    scaled = [base._replace(conc=base.conc * jnp.float32(10.0**k)) for k in (0, -3, 3, 6)]
    runs = _searches(env, TINY, scaled, trials=4)
    paths = [np.asarray(r.trajectory[..., :3]) for r in runs]
    for r, path in zip(runs[1:], paths[1:], strict=True):
        np.testing.assert_array_equal(path[:, :10], paths[0][:, :10])
        same = [np.array_equal(a, b) for a, b in zip(path, paths[0], strict=True)]
        assert sum(same) >= 3, same
        assert abs(float(np.asarray(r.success).mean())
                   - float(np.asarray(runs[0].success).mean())) <= 0.125
        # the model's fit is scale-free too: where a whole path is the same, so is its fit
        fit, fit0 = (np.asarray(x.metrics["report_model_fit"]) for x in (r, runs[0]))
        np.testing.assert_allclose(fit[same], fit0[same], atol=2e-4)
    old = _searches(env, InfotaxisConfig(amplitude="prior", hypotheses=3,
                                         belief_coarsening=2.0), scaled[:1] + scaled[2:3])
    assert not np.array_equal(np.asarray(old[0].trajectory), np.asarray(old[1].trajectory))


def test_the_model_fit_tells_a_plume_from_its_readings_scrambled(small_field):
    """The same readings moved to other places (a permutation over the field's points) have
    nothing a plume explains: every agent's belief predicts them worse than readings with no
    place in them (fit below 0), where on the plume itself the fit is above 0 on average. Over
    searches this short (tens of readings) the margins are hundredths of a nat per reading:
    the belief pays for not knowing the source, so one trial on the plume may fall below 0
    (docs/worlds.md); the mean over trials tells them apart."""
    from mbmarl.core.rollout import summarize_report

    env = PlumeEnv(small_field, num_agents=2, max_steps=30)
    base = env.default_params()
    rng = np.random.default_rng(0)
    scrambled = base._replace(conc=base.conc[rng.permutation(base.conc.shape[0])])
    cfg = InfotaxisConfig(hypotheses=8, belief_coarsening=2.0)  # 3: too few to fit the plume
    plume, scr = (summarize_report(jax.device_get(r.metrics))
                  for r in _searches(env, cfg, [base, scrambled], trials=4, steps=30))
    assert plume["model_fit"] > 0.01 and scr["model_fit"] < -0.01
    assert scr["model_fit_below_zero"] == 1.0 and plume["model_fit_below_zero"] <= 0.5


def test_coordinates_in_any_frame_give_the_same_search(small_field, make_grid_field):
    """UTM-like offsets (500 km, 4100 km) cost no precision: identical paths; the field turned
    by 90 degrees is found as often (the prior's heading covers the circle)."""
    from mbmarl.fields.field import Field

    pts, conc = np.asarray(small_field.points), np.asarray(small_field.conc)
    shifted = Field.from_arrays(pts + np.array([500000.0, 4100000.0, 0.0]), conc)
    turned = Field.from_arrays(np.stack([-pts[:, 1], pts[:, 0], pts[:, 2]], 1), conc)
    runs = []
    for f in (small_field, shifted, turned):
        env = PlumeEnv(f, num_agents=2, max_steps=40)
        runs += _searches(env, TINY, [env.default_params()], trials=4, steps=40)
    np.testing.assert_array_equal(np.asarray(runs[0].trajectory), np.asarray(runs[1].trajectory))
    ok = [float(np.asarray(r.success).mean()) for r in runs]
    assert ok[0] >= 0.75 and abs(ok[2] - ok[0]) <= 0.25, ok


def test_the_marginal_likelihood_is_the_exact_integral_over_the_release():
    """On one hypothesis and two cells, the belief's increments sum to the log of the
    likelihood integrated over log q numerically (up to the improper prior's constant, which is
    the same for every cell), fused one reading at a time or all in one update; the first
    detection says only that something was read."""
    from jax.scipy.stats import norm

    from mbmarl.algos import plume_marginal as pm

    phys = pb.Physics(*(np.array([v]) for v in (0.1, 0.0, 1.0, 1.0, 1e-3)))
    plume = pb.plume(np.zeros((3, 2)) + np.array([[0.0], [3.0], [0.0]]) * np.arange(2), 0.5,
                     phys, 1.0, 0.0, 4)
    xs = np.array([[2.0, 0, 0], [5.0, 1, 0], [8.0, -1, 0], [3.0, 2, 0], [20.0, 9, 0]], np.float32)
    ys = np.array([0.3, 0.0, 0.05, 0.2, 0.0], np.float32)
    st, total = pm.empty(1, 2), np.zeros(2)
    mus = []
    # compiled once per shape: op by op, this test was 16 s of small compiles
    mean_conc = jax.jit(pb.log_mean_conc)
    fuse = jax.jit(lambda st, mu, y, on: pm.update(plume, st, pm.records(plume, mu, y), on))
    for x, y in zip(xs, ys, strict=True):
        mu = mean_conc(plume, jnp.asarray(x))
        mus.append(np.asarray(mu[0], np.float64))
        inc, st = fuse(st, mu[None], jnp.float32([y]), jnp.ones(1, bool))
        total += np.asarray(inc[0], np.float64)
        if len(mus) == 1:  # the first reading, a detection: P(above the threshold)
            np.testing.assert_allclose(
                np.asarray(inc[0]), np.asarray(norm.logcdf(mu[0] - np.log(1e-3))), rtol=1e-5)
    u = np.linspace(-40, 40, 200001)  # log release
    rho, det = np.log(1e-3), ys > 0
    logp = np.zeros((2, u.size))
    for mu, y in zip(mus, ys, strict=True):
        if y > 0:  # a density of log y above the threshold u + rho
            ly = np.log(float(y))
            logp += np.where(ly >= u + rho, -0.5 * (ly - u - mu[:, None]) ** 2
                             - 0.5 * np.log(2 * np.pi), -np.inf)
        else:
            logp += np.asarray(norm.logcdf(rho - mu))[:, None]
    ref = np.log(np.exp(logp).sum(1) * (u[1] - u[0]))
    at_once, _ = fuse(pm.empty(1, 2), jnp.asarray(np.stack(mus)[:, None], jnp.float32),
                      jnp.asarray(ys), jnp.ones(len(ys), bool))
    at_once = np.asarray(at_once[0], np.float64)
    np.testing.assert_allclose(at_once - at_once[0], ref - ref[0], atol=2e-3)
    # the first detection's increment is a probability, the integral's a density over log q:
    # the difference is the same constant for both cells
    np.testing.assert_allclose(total - total[0], ref - ref[0], atol=2e-3)
    assert det.sum() == 3


def test_a_threshold_in_the_sensors_units_sets_each_release(small_field):
    """A known threshold (any unit, above 1 too) with the default amplitude: the hypotheses'
    releases are the threshold over their contrasts, and the readings' model is the direct one;
    a field of readings all zero or all equal is refused before any search."""
    env = PlumeEnv(small_field, num_agents=1, max_steps=5)
    cfg = InfotaxisConfig(hypotheses=5, belief_coarsening=2.0, threshold=250.0)
    m = build_model(env, cfg)
    assert not m.marginal
    np.testing.assert_allclose(np.exp(np.asarray(m.plume.log_tau)), 250.0, rtol=1e-5)
    contrast = pb.draw(cfg.prior(), 5).threshold
    np.testing.assert_allclose(np.exp(np.asarray(m.plume.log_q)), 250.0 / contrast, rtol=1e-5)
    assert build_model(env, TINY).marginal
    from mbmarl.fields.field import Field, FieldError

    for conc in (np.zeros(small_field.n), np.full(small_field.n, 3.0)):
        with pytest.raises(FieldError, match="equal"):
            Field.from_arrays(small_field.points, conc)


def test_trials_one_after_another_are_the_batchs_trials(small_field):
    """``sequential`` (infotaxis's evaluation: each trial ends when it ends) draws the same
    starts and makes the same searches as the vmapped batch."""
    from mbmarl.algos import registry

    assert registry.get(INFOTAXIS).sequential
    env = PlumeEnv(small_field, num_agents=2, max_steps=20)
    ctl = infotaxis_controller(build_model(env, TINY), 0.5, True)
    runs = [run_trials(env, env.default_params(), ctl, jax.random.PRNGKey(9), 3, 20, True, seq)
            for seq in (False, True)]
    np.testing.assert_array_equal(np.asarray(runs[0].trajectory), np.asarray(runs[1].trajectory))
    np.testing.assert_array_equal(np.asarray(runs[0].steps), np.asarray(runs[1].steps))


def test_the_fitted_oracle_finds_a_steady_plumes_current_in_any_unit(steady_field):
    """On the steady plume (current 0.1 m/s along +x, the model's own class) the hypothesis
    fitted to the whole field points the current downstream, and readings x 1000 fit the same
    knobs (the release integrated out)."""
    from mbmarl.algos.plume_fit import fitted_physics
    from mbmarl.fields.field import Field

    cfg = InfotaxisConfig(model="fitted")
    fit = fitted_physics(steady_field, cfg)
    assert fit.count == 1 and float(fit.release[0]) == 1.0
    # a run builds each seed's controller inside a traced map: the fit must not be traced
    # (it raised TracerArrayConversionError there and stopped the any-field study's oracle)
    traced = jax.jit(lambda: jnp.asarray(fitted_physics(steady_field, cfg).current))()
    np.testing.assert_allclose(np.asarray(traced), np.asarray(fit.current), rtol=1e-6)
    assert abs(np.angle(np.exp(1j * float(fit.heading[0])))) < 0.3
    scaled = Field.from_arrays(steady_field.points, np.asarray(steady_field.conc) * 1000.0)
    again = fitted_physics(scaled, cfg)
    for k in ("current", "heading", "diffusivity", "threshold"):
        np.testing.assert_allclose(getattr(again, k), getattr(fit, k), rtol=1e-2, atol=1e-3)


def _corner_field():
    """A 2 m grid (11 x 11 x 3) whose plume is a patch in one corner: every other point reads
    0, as most of a held-out field does where its plume leaves the box."""
    from mbmarl.fields import Field

    axes = [np.arange(n) * 2.0 for n in (11, 11, 3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(pts - np.array([2.0, 18.0, 2.0]), axis=1)
    return Field.from_arrays(pts, np.where(d <= 6.0, np.exp(-d / 3.0), 0.0), name="corner")


def test_a_cast_before_detection_goes_straight_until_a_reading_is_heard():
    env = PlumeEnv(_corner_field(), num_agents=3, max_steps=60)
    cfg = InfotaxisConfig(hypotheses=4, belief_coarsening=1.0, before_detection="cast")
    flight = _fly(env, infotaxis_controller(build_model(env, cfg), 0.0), jax.random.PRNGKey(4),
                  30)
    before, casting, ever = np.zeros(3, bool), 0, False
    for t, (obs, a, cs) in enumerate(flight):
        heard = np.asarray(cs.cast[0])
        assert (heard >= before).all()  # once heard, an agent searches by infotaxis for good
        # p 0: every agent fuses every new reading, so each has heard once anyone read > 0
        ever |= bool((np.asarray(obs)[:, 3] > 0).any())
        assert (heard == ever).all(), t
        if t and not heard.any():
            moved = np.any(np.asarray(obs)[:, :3] != np.asarray(flight[t - 1][0])[:, :3], -1)
            assert np.all((np.asarray(a) == np.asarray(flight[t - 1][1])) | ~moved), t
            casting += 1
        before = heard
    assert casting >= 3 and ever  # it cast for a while, then someone read the plume


def test_an_idle_cast_leaves_the_infotactic_move_only_for_one_that_reads_nothing_new():
    from mbmarl.envs.plume import land, snap

    env = PlumeEnv(_corner_field(), num_agents=3, max_steps=60)
    cfg = InfotaxisConfig(hypotheses=4, belief_coarsening=1.0, before_detection="idle-cast")
    ctl = infotaxis_controller(build_model(env, cfg), 0.0)
    p = env.default_params()
    idle = 0
    for obs, a, cs in _fly(env, ctl, jax.random.PRNGKey(4), 25):
        heard, heading = np.asarray(cs.cast[0]), np.asarray(cs.cast[1])
        to = np.asarray(land(p, snap(p, obs[:, :3]), a)[0])
        new = ~np.asarray(cs.visited)[np.arange(3), to]
        # before a detection: the cast's heading, or a move to a point with no reading yet
        assert np.all(heard | (np.asarray(a) == heading) | new)
        idle += int((~heard & (np.asarray(a) != heading)).sum())
    assert idle > 0  # it did take infotactic moves before any detection
