"""The robot's install: robot/pyproject.toml builds ``mbmarl-robot`` (numpy only) into a fresh
virtual environment with no JAX, and an exported bundle flies there exactly as it flies here."""

from __future__ import annotations

import json
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest
from test_deploy import AGENTS, bundle_dir, run_folder  # noqa: F401  (the fixtures)

ROBOT = Path(__file__).resolve().parents[1] / "robot"

# what the robot runs: every agent of the bundle on a fixed stream of states and link losses
FLY = """
import json, sys
import numpy as np
from mbmarl.deploy.runtime import Agent, Bundle
bundle, states, lost = Bundle.load(sys.argv[1]), np.load(sys.argv[2]), np.load(sys.argv[3])
n = bundle.num_agents
robots = [Agent(bundle, i) for i in range(n)]
acts = [[int(r.start(states[0])) for r in robots]]
for t in range(1, len(states)):
    row = []
    for i, r in enumerate(robots):
        for j in range(n):
            if not lost[t, i, j]:
                r.receive(j, states[t, j])
        row.append(int(r.decide(states[t, i])))
    acts.append(row)
heavy = sorted(m for m in ("jax", "jaxlib", "scipy", "optax", "onnx") if m in sys.modules)
print(json.dumps({"actions": acts, "heavy": heavy}))
"""


# an infotaxis bundle's agents on the same stream, ties broken by fixed draws
FLY_PLANNER = """
import json, sys
import numpy as np
from mbmarl.deploy.policy_bundle import PolicyBundle
bundle, states, lost = PolicyBundle.load(sys.argv[1]), np.load(sys.argv[2]), np.load(sys.argv[3])
n = bundle.num_agents
robots = [bundle.agent(i) for i in range(n)]
ties = np.random.default_rng(0).random((len(states), n, robots[0].planner.num_actions))
acts = [[int(r.start(states[0, i], ties[0, i])) for i, r in enumerate(robots)]]
for t in range(1, len(states)):
    row = []
    for i, r in enumerate(robots):
        for j in range(n):
            if j != i and not lost[t, i, j]:
                r.receive(j, states[t, j])
        row.append(int(r.decide(states[t, i], ties[t, i])))
    acts.append(row)
heavy = sorted(m for m in ("jax", "jaxlib", "scipy", "optax", "onnx") if m in sys.modules)
print(json.dumps({"actions": acts, "heavy": heavy}))
"""


def _fly(python, bundle, tmp_path, script=FLY, box=(60, 60, 10)) -> dict:
    rng = np.random.default_rng(3)
    states = (rng.random((40, AGENTS, 4)) * [*box, 1]).astype(np.float32)
    np.save(tmp_path / "states.npy", states)
    np.save(tmp_path / "lost.npy", rng.random((40, AGENTS, AGENTS)) < 0.5)
    (tmp_path / "fly.py").write_text(script)
    out = subprocess.run([str(python), str(tmp_path / "fly.py"), str(bundle),
                          str(tmp_path / "states.npy"), str(tmp_path / "lost.npy")],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.slow
def test_the_robot_package_flies_a_bundle_without_jax(bundle_dir, small_field,  # noqa: F811
                                                      tmp_path):
    env_dir = tmp_path / "robot-venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    pip = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                          str(ROBOT)], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr
    probe = subprocess.run([str(python), "-c", "import jax"], capture_output=True, text=True)
    assert probe.returncode != 0 and "No module named 'jax'" in probe.stderr
    there = _fly(python, bundle_dir, tmp_path)
    here = _fly(sys.executable, bundle_dir, tmp_path)
    assert there["heavy"] == []  # the robot side imports numpy and the standard library only
    assert there["actions"] == here["actions"]
    assert len({a for row in there["actions"] for a in row}) > 1  # it did decide something

    from mbmarl.algos.infotaxis import InfotaxisConfig
    from mbmarl.algos.registry import INFOTAXIS
    from mbmarl.deploy.planner_export import export_planner_bundle
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.envs.registry import env_spec

    planner = tmp_path / "infotaxis-bundle"
    env = PlumeEnv(small_field, num_agents=AGENTS, max_steps=40)
    export_planner_bundle(INFOTAXIS, env, env_spec("plume", agents=AGENTS), InfotaxisConfig(
        hypotheses=6, belief_coarsening=2.0), planner, 0.5, {"source": "test"})
    there = _fly(python, planner, tmp_path, FLY_PLANNER, (20, 20, 8))
    here = _fly(sys.executable, planner, tmp_path, FLY_PLANNER, (20, 20, 8))
    assert there["heavy"] == [] and there["actions"] == here["actions"]
    assert len({a for row in there["actions"] for a in row}) > 1
