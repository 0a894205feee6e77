"""The searcher with memory on the robot side: the numpy runtime and the ONNX graph decide as
the JAX policy does, decision by decision, on a recorded episode."""

from __future__ import annotations

import subprocess
import sys

import jax
import numpy as np
import onnxruntime as ort
import pytest

from mbmarl.algos.recurrent import controller, init_net
from mbmarl.deploy.memory_runtime import MemoryAgent
from mbmarl.deploy.onnx_graphs import recurrent_model
from mbmarl.envs.plume import PlumeEnv

AGENTS, STEPS = 3, 40


@pytest.fixture(scope="module")
def trained(small_field):
    """A policy whose greedy moves vary: initial weights with the GRU and the policy head
    spread (as test_deploy.py spreads its networks; export and parity do not depend on
    training)."""
    env = PlumeEnv(small_field, num_agents=AGENTS, max_steps=STEPS)
    params = init_net(jax.random.PRNGKey(3), env.obs_dim, env.num_actions, 16,
                      np.asarray(env.obs_scale(), np.float32))
    params = jax.tree_util.tree_map(np.asarray, params)
    params["gru"] = {k: v * 3.0 for k, v in params["gru"].items()}
    params["pi"]["w"] = params["pi"]["w"] * 30.0
    return env, params


def _recorded(env, params):
    """The JAX controller's episode: the observation it saw and the action it took, each step."""
    ctl = controller(params)
    p = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(5), p)
    cs = ctl.init(None, obs)
    act, step = jax.jit(ctl.act), jax.jit(env.step)  # one compile each, not one per op
    seen, acts = [], []
    for t in range(STEPS):
        a, cs = act(None, cs, obs)
        seen.append(np.asarray(obs))
        acts.append(np.asarray(a))
        obs, state, *_ = step(jax.random.PRNGKey(100 + t), state, a, p)
    return np.stack(seen), np.stack(acts)


def test_numpy_and_onnx_decide_as_the_jax_policy_on_a_recorded_episode(trained):
    env, params = trained
    seen, acts = _recorded(env, params)
    assert len(np.unique(acts)) > 1  # a walk, not one repeated move
    agent = MemoryAgent(params)
    got = [agent.start(seen[0])] + [agent.decide(o) for o in seen[1:]]
    np.testing.assert_array_equal(np.stack(got), acts)
    sess = ort.InferenceSession(recurrent_model(params).SerializeToString(),
                                providers=["CPUExecutionProvider"])
    h = np.zeros((AGENTS, 16), np.float32)
    prev = np.full(AGENTS, env.num_actions, np.int64)
    for t in range(STEPS):
        action, h, _ = sess.run(["action", "h_next", "logits"],
                                {"obs": seen[t], "prev_action": prev, "h": h})
        np.testing.assert_array_equal(action, acts[t])
        prev = action
    np.testing.assert_allclose(h, agent.h, rtol=1e-4, atol=1e-5)


def test_the_memory_matters_and_a_mission_starts_empty(trained):
    env, params = trained
    seen, _ = _recorded(env, params)
    agent = MemoryAgent(params)
    agent.start(seen[0])
    for o in seen[1:10]:
        agent.decide(o)
    carried = agent.h.copy()
    agent.start(seen[0])  # a new mission forgets the last one
    assert not np.allclose(agent.h, carried)
    with pytest.raises(ValueError, match="decide before start"):
        MemoryAgent(params).decide(seen[0])


def test_the_memory_runtime_imports_numpy_and_nothing_of_the_package():
    code = ("import sys, mbmarl.deploy.memory_runtime as m; "
            "print(sorted(k for k in sys.modules if k.startswith(('jax', 'mbmarl.algos', "
            "'onnx', 'mbmarl.core'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
