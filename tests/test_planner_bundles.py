"""The model-based searchers on a robot (planner bundles): infotaxis's and gradient ascent's
numpy runtimes fly the compiled searchers' missions (the same steps and successes on a small
field; infotaxis's belief a distribution), a bundle is exported for a world from the command
line or a run and flown by ``deploy simulate`` (in another field too), and a tampered bundle or
a backend it lacks is one line, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_policy_bundle import _retamper

from mbmarl import cli
from mbmarl.algos.infotaxis import InfotaxisConfig, build_model, infotaxis_controller
from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MAAC, REINFORCE
from mbmarl.core import loop
from mbmarl.core.rollout import run_trials
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.planner_export import export_planner_bundle
from mbmarl.deploy.policy_bundle import PolicyBundle
from mbmarl.deploy.simulate_policy import fly_policy
from mbmarl.envs.plume import PlumeEnv
from mbmarl.envs.registry import make_env
from mbmarl.fields import save_field
from mbmarl.fields.synth import steady_plume
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run_config import RunConfig

AGENTS, STEPS, P = 3, 30, 0.5
CONFIGS = {
    # the default model (the release integrated out, moves on the landing graph), planned on
    # 4 of 12 hypotheses
    "marginal-moves": InfotaxisConfig(hypotheses=12, plan_hypotheses=4, belief_coarsening=1.0),
    # a threshold the user states (the release among the hypotheses), Manhattan distances
    "threshold-manhattan": InfotaxisConfig(hypotheses=6, belief_coarsening=2.0, threshold=1e-3,
                                           distance="manhattan"),
}


class _Spec:
    def to_dict(self):
        return {"env": "plume", "note": "a test's field"}


@pytest.fixture(scope="module")
def env(small_field):
    return PlumeEnv(small_field, num_agents=AGENTS, max_steps=STEPS)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_numpy_flies_the_compiled_searchers_missions(env, tmp_path, name):
    cfg = CONFIGS[name]
    ctl = infotaxis_controller(build_model(env, cfg), P, cfg.space_aware)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 3, STEPS)
    export_planner_bundle(INFOTAXIS, env, _Spec(), cfg, tmp_path / "b", P, {"source": "test"})
    pb = PolicyBundle.load(tmp_path / "b")
    m = fly_policy(pb, env, 3, P, seed=0, record=True)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
    np.testing.assert_allclose(m.returns, np.asarray(r.returns), rtol=1e-6, atol=1e-3)
    assert len(np.unique(np.asarray(r.steps))) > 1  # the agents did different things
    belief = m.replay["views"]["belief"]
    np.testing.assert_allclose(belief.sum(-1), 1.0, atol=1e-6)
    assert belief.shape[1] == m.replay["cells"].shape[1]


def test_a_robot_agent_is_a_distribution_that_rules_out_where_it_stands(env, tmp_path):
    cfg = CONFIGS["marginal-moves"]
    export_planner_bundle(INFOTAXIS, env, _Spec(), cfg, tmp_path / "b", P, {"source": "test"})
    agent = PolicyBundle.load(tmp_path / "b").agent(1)
    pts, conc = np.asarray(env.field.points - env.field.lower), np.asarray(env.field.conc)
    own = np.array([*pts[100], conc[100]], np.float32)
    a = agent.start(own)
    assert 0 <= a < env.num_actions
    agent.receive(0, np.array([*pts[400], conc[400]], np.float32))
    agent.decide(own)
    pl = agent.planner
    np.testing.assert_allclose(np.exp(pl.logb.astype(np.float64)).sum(), 1.0, atol=1e-5)
    near = ((pl.c["cells"] - pts[100][:, None]) ** 2).sum(0) <= pl.c["detect2"]
    assert near.any() and np.exp(pl.logb[:, near]).max() == 0.0  # not found where it stands
    assert pl.visited.sum() == 2  # its own point and the one received, each once
    with pytest.raises(BundleError, match="received a message from itself"):
        agent.receive(1, own)
    with pytest.raises(BundleError, match="NaN or inf"):
        agent.receive(2, np.array([1.0, 2.0, np.nan, 0.0]))


def test_export_searcher_and_simulate_from_the_command_line(small_field, tmp_path, capsys):
    field = save_field(small_field, tmp_path / "small.npz")
    out = tmp_path / "bundle"
    args = ["export", "searcher", INFOTAXIS, "--field", str(field), "--agents", "2",
            "--max-steps", "15", "--set", "hypotheses=4", "--set", "belief_coarsening=2",
            "--out", str(out), "--json"]
    assert cli.main(args) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["algorithm"] == INFOTAXIS and said["agents"] == 2
    assert cli.main(args) == 2  # the folder exists
    assert "exists" in capsys.readouterr().err
    assert cli.main(["export", "searcher", INFOTAXIS, "--env", "grid", "--out",
                     str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err
    assert "needs concentration, one-field, which --env grid lacks" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "g").exists()
    assert cli.main(["deploy", "simulate", str(out), "--missions", "2", "--json"]) == 0
    flown = json.loads(capsys.readouterr().out)
    assert flown["missions"] == 2 and flown["algorithm"] == INFOTAXIS
    assert flown["comm_loss"] == 0.5 and flown["ms_per_decision"] > 0
    assert cli.main(["deploy", "simulate", str(out), "--backend", "onnxruntime"]) == 2
    err = capsys.readouterr().err
    assert "no ONNX graph" in err and "Traceback" not in err and len(err.splitlines()) == 1
    # another field of other points: the planner is rebuilt there from the bundle's options
    other = save_field(steady_plume(extent=(16.0, 24.0, 6.0), spacing=2.0,
                                    source=(8.0, 12.0, 2.0)), tmp_path / "other.npz")
    assert cli.main(["deploy", "simulate", str(out), "--field", str(other), "--missions", "1",
                     "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["field"] == str(other)


def test_export_onnx_of_a_run_that_evaluated_it(small_field, tmp_path, capsys):
    field = save_field(small_field, tmp_path / "small.npz")
    cfg = RunConfig.from_dict({"env": "plume", "field": str(field), "agents": 2, "seeds": 1,
                               "max_steps": 15, "algorithms": [INFOTAXIS],
                               INFOTAXIS: {"hypotheses": 3, "belief_coarsening": 2.0}})
    folder = RunFolder(tmp_path / "run")
    folder.write_config(cfg, make_env(cfg.env_spec()).spec)
    assert cli.main(["export", "onnx", str(tmp_path / "run"), "--algorithm", INFOTAXIS,
                     "--out", str(tmp_path / "b"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["agents"] == 2
    pb = PolicyBundle.load(tmp_path / "b")
    assert pb.planner[0]["log_q"].shape == (3,) and pb.meta["source_run"]


@pytest.mark.parametrize("edit, needle", [
    (dict(edit_weights=lambda a: a.update({"infotaxis/table": a["infotaxis/table"] + 1e6})),
     "table must hold whole numbers"),
    (dict(edit_weights=lambda a: a.pop("infotaxis/points")), "infotaxis/points must be"),
    (dict(edit_weights=lambda a: a.update({"infotaxis/decay": a["infotaxis/decay"][:2]})),
     "infotaxis/decay must be an array of shape"),
    (dict(edit_weights=lambda a: a.update({"infotaxis/sigma": np.float32(-1.0)})),
     "sigma must be positive"),
    (dict(edit_meta=lambda m: m["planner"].update(plan=0)), "plan must be >= 1"),
    (dict(edit_meta=lambda m: m["planner"].pop("stay")), "planner must give"),
    (dict(edit_meta=lambda m: m.update(num_actions=5)), "6 moves, the bundle says 5"),
], ids=["table", "no-points", "decay-shape", "sigma", "plan", "settings", "actions"])
def test_a_tampered_planner_bundle_is_one_line(env, tmp_path, capsys, edit, needle):
    b = tmp_path / "b"
    export_planner_bundle(INFOTAXIS, env, _Spec(),
                          InfotaxisConfig(hypotheses=4, belief_coarsening=2.0), b, P,
                          {"source": "test"})
    _retamper(b, **edit)
    assert cli.main(["deploy", "simulate", str(b), "--missions", "1"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_the_planner_runtime_imports_numpy_alone():
    code = ("import sys, mbmarl.deploy.infotaxis_runtime, mbmarl.deploy.gradient_runtime, "
            "mbmarl.deploy.actor_runtime, mbmarl.deploy.tracking_runtime, "
            "mbmarl.deploy.policy_bundle; "
            "bad = [m for m in ('jax', 'scipy', 'onnxruntime') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_gradient_ascent_flies_the_compiled_rules_missions(env, tmp_path, capsys, monkeypatch):
    """Its numpy rule, on the compiled evaluation's Gumbel draws: the same steps, successes
    and returns; exported and flown from the command line too."""
    from mbmarl.algos.gradient import gradient_ascent

    ctl = gradient_ascent(env.num_actions)
    r = run_trials(env, env.default_params(), ctl, loop.phase_key(0, "evaluate"), 4, STEPS)
    export_planner_bundle(GRADIENT, env, _Spec(), None, tmp_path / "g", P, {"source": "t"})
    m = fly_policy(PolicyBundle.load(tmp_path / "g"), env, 4, P, seed=0)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
    np.testing.assert_allclose(m.returns, np.asarray(r.returns), rtol=1e-6, atol=1e-3)
    assert len(np.unique(np.asarray(r.steps))) > 1
    assert cli.main(["export", "searcher", GRADIENT, "--agents", "2", "--out",
                     str(tmp_path / "g2"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["algorithm"] == GRADIENT
    from mbmarl.deploy import simulate

    monkeypatch.setattr(simulate, "PROGRESS_S", -1.0)  # a long flight says how far it is
    assert cli.main(["deploy", "simulate", str(tmp_path / "g2"), "--missions", "1", "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["missions"] == 1
    assert "step 1/1000: 2 of 2 agents still searching" in out.err
    assert cli.main(["bench", "deploy", str(tmp_path / "g2"), "--missions", "1"]) == 2
    err = capsys.readouterr().err
    assert "deploy simulate reports this bundle's time per decision" in err
    assert len(err.splitlines()) == 1


def test_the_robot_loop_example_flies_a_planner_bundle(small_field, tmp_path, capsys,
                                                       monkeypatch):
    """examples/robot_loop.py as a user runs it, on an infotaxis bundle of a field file."""
    import runpy
    from pathlib import Path

    field = save_field(small_field, tmp_path / "small.npz")
    assert cli.main(["export", "searcher", INFOTAXIS, "--field", str(field), "--agents", "2",
                     "--set", "hypotheses=4", "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    script = Path(__file__).resolve().parents[1] / "examples" / "robot_loop.py"
    monkeypatch.setattr(sys, "argv", [str(script), str(tmp_path / "b"), "--steps", "4"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(script), run_name="__main__")
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "step 0: highest reading" in out and "step 3:" in out


@pytest.mark.parametrize("algo", [MAAC, REINFORCE])
def test_an_actor_bundle_flies_the_compiled_controllers_missions(tmp_path, capsys, algo):
    """MAAC's actors and REINFORCE's policies exported from a run (weights spread so that the
    agents' moves vary) fly the compiled greedy controller's missions in numpy."""
    import jax

    from mbmarl.algos import maac, maac_update, reinforce
    from mbmarl.algos.registry import get
    from mbmarl.deploy.actor_export import OUT

    cfg = RunConfig.from_dict({"env": "plume", "agents": 2, "max_steps": 20, "seeds": 1,
                               "algorithms": [algo]})
    renv = make_env(cfg.env_spec())
    folder = RunFolder(tmp_path / "run")
    folder.write_config(cfg, renv.spec)
    section = cfg.section(get(algo))
    key = jax.random.PRNGKey(3)
    if algo == MAAC:
        params = jax.tree_util.tree_map(np.asarray,
                                        maac_update.init_agents(key, renv, section)[0])
        params["layers"][-1]["w"] = params["layers"][-1]["w"] * 30.0  # saturated ties too
        ctl = maac.controller(params)
    else:
        params = jax.tree_util.tree_map(np.asarray, reinforce.init_agents(key, renv, section))
        params["policy"]["w"] = params["policy"]["w"] * 30.0
        ctl = reinforce.controller(params)
    folder.save_params(0, {algo: params})
    assert cli.main(["export", "onnx", str(tmp_path / "run"), "--algorithm", algo, "--out",
                     str(tmp_path / "b"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["algorithm"] == algo
    r = run_trials(renv, renv.default_params(), ctl, loop.phase_key(0, "evaluate"), 3, 20)
    m = fly_policy(PolicyBundle.load(tmp_path / "b"), renv, 3, 0.5, seed=0)
    np.testing.assert_array_equal(m.steps, np.asarray(r.steps))
    np.testing.assert_array_equal(m.success, np.asarray(r.success))
    np.testing.assert_allclose(m.returns, np.asarray(r.returns), rtol=1e-6, atol=1e-3)
    assert len(np.unique(np.asarray(r.returns))) > 1  # the agents did different things
    b = tmp_path / "b"
    _retamper(b, edit_meta=lambda meta: meta.update(actor_out="sigmoid"))
    assert cli.main(["deploy", "simulate", str(b), "--missions", "1"]) == 2
    assert "actor_out must be one of tanh, none" in capsys.readouterr().err
    _retamper(b, edit_meta=lambda meta: meta.update(actor_out=OUT[algo]),
              edit_weights=lambda a: a.update({"actor/scale": a["actor/scale"][:1]}))
    assert cli.main(["deploy", "simulate", str(b), "--missions", "1"]) == 2
    err = capsys.readouterr().err
    assert "actor/scale must be [2, 4]" in err and len(err.splitlines()) == 1
    assert "Traceback" not in err
