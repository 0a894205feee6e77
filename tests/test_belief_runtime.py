"""The belief-input searcher on the robot side: the numpy encoder and agent decide as the
compiled controller does, decision by decision, alone and with every message arriving."""

from __future__ import annotations

import subprocess
import sys

import jax
import numpy as np
import pytest
from scipy.special import log_ndtr as scipy_log_ndtr

from mbmarl.algos.belief_input import BeliefInputConfig, encoder_constants, encoder_from
from mbmarl.algos.recurrent import controller, init_net
from mbmarl.deploy.belief_runtime import BeliefAgent, BeliefEncoder, log_ndtr
from mbmarl.envs.plume import PlumeEnv

AGENTS, STEPS = 3, 30
CFG = BeliefInputConfig(hypotheses=8, belief_spacing=4.0, view_spacing=4.0, hidden=16)


@pytest.fixture(scope="module")
def setup(small_field):
    env = PlumeEnv(small_field, num_agents=AGENTS, max_steps=STEPS)
    consts = encoder_constants(env, CFG)
    enc = encoder_from(consts)
    params = init_net(jax.random.PRNGKey(3), enc.dim, env.num_actions, 16, enc.scale)
    params = jax.tree_util.tree_map(np.asarray, params)
    params["gru"] = {k: v * 3.0 for k, v in params["gru"].items()}  # moves that vary
    params["pi"]["w"] = params["pi"]["w"] * 30.0
    return env, consts, enc, params


def _recorded(env, enc, params, p):
    ctl = controller(params, enc, p)
    ep = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(5), ep)
    cs = ctl.init(None, obs)
    act, step = jax.jit(ctl.act), jax.jit(env.step)  # one compile each, not one per op
    seen, acts = [], []
    for t in range(STEPS):
        a, cs = act(jax.random.PRNGKey(t), cs, obs)
        seen.append(np.asarray(obs))
        acts.append(np.asarray(a))
        obs, state, *_ = step(jax.random.PRNGKey(100 + t), state, a, ep)
    return np.stack(seen), np.stack(acts)


def test_log_ndtr_matches_scipy_far_into_the_tail():
    z = np.concatenate([np.linspace(-40, 8, 2001), [-1e3, 0.0]])
    np.testing.assert_allclose(log_ndtr(z), scipy_log_ndtr(z), rtol=2e-6, atol=1e-7)
    np.testing.assert_allclose(log_ndtr(z.astype(np.float32)), scipy_log_ndtr(z), rtol=1e-5,
                               atol=1e-6)


@pytest.mark.parametrize("p", [1.0, 0.0])
def test_numpy_agents_decide_as_the_compiled_controller(setup, p):
    env, consts, enc, params = setup
    seen, acts = _recorded(env, enc, params, p)
    assert len(np.unique(acts)) > 1
    agents = [BeliefAgent(consts, params, index=i) for i in range(AGENTS)]
    got = []
    for t in range(STEPS):
        row = []
        for i, ag in enumerate(agents):
            if p == 0.0:
                for j in range(AGENTS):
                    if j != i:
                        ag.receive(j, seen[t, j])
            row.append(ag.start(seen[t, i]) if t == 0 else ag.decide(seen[t, i]))
        got.append(row)
    np.testing.assert_array_equal(np.asarray(got), acts)


def test_the_numpy_belief_is_the_compiled_one(setup):
    env, consts, enc, _ = setup
    pts = np.asarray(env.default_params().points)
    conc = np.asarray(env.default_params().conc)
    obs = np.concatenate([pts[[5, 300, 500]], conc[[5, 300, 500], None]], 1).astype(np.float32)
    s = jax.jit(enc.init)(None, obs)  # compiled once: op by op this was 14 s of compiles
    s, feats = jax.jit(enc.step)(jax.random.PRNGKey(0), s, obs, 0.0)
    ours = BeliefEncoder(consts)
    ours.start()
    ours.update([(j, obs[j]) for j in range(3)], obs[0, :3])
    np.testing.assert_allclose(ours.features(obs[0, :3], obs[0, 3]), feats[0], atol=1e-5)
    np.testing.assert_allclose(np.exp(ours.logb), np.exp(np.asarray(s[0][0])), atol=1e-6)


def test_the_runtime_imports_numpy_alone():
    code = ("import sys, mbmarl.deploy.belief_runtime; "
            "bad = [m for m in ('jax', 'scipy', 'onnxruntime') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
