"""The behavior selector learns (issue 35): given one behavior known to be far better than the
others, online training makes the greedy selectors pick it, where their untrained start and
random switching among the same behaviors do not.

The world is the 8 x 8 grid (goal at (6, 6), starts in the upper-left quadrant). The planted
behaviors are exact Q-networks: "right while x <= 5, then down" reaches the goal from every
start; "always left" and "always up" walk into the wall (-10, the agent's episode ends).
The good one is behavior 1, so neither first-index ties nor a constant pick of 0 can pass."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.candidates import candidate_set
from mbmarl.algos.registry import BCQ, GRADIENT, RANDOM
from mbmarl.algos.selector import SelectorConfig, make_mbmarl, mbmarl_controller
from mbmarl.algos.switching import random_switch_controller
from mbmarl.core.inputs import RunInputs
from mbmarl.core.rollout import run_trials
from mbmarl.envs import GridEnv

RIGHT, LEFT, DOWN, UP = range(4)  # mbmarl.envs.grid.MOVES


def _net(w1, b1, w2, b2, d):
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return {"scale": jnp.ones(d, jnp.float32),
            "layers": [{"w": f(w1), "b": f(b1)}, {"w": f(w2), "b": f(b2)}]}


def planted(env):
    d, a, edge = env.obs_dim, env.num_actions, env.size - 2.5
    w1 = np.zeros((d, 2))
    w1[0] = [-1.0, 1.0]  # h0 = relu(edge - x) > 0 left of the goal's column, h1 right of it
    w2 = np.zeros((2, a))
    w2[0, RIGHT] = w2[1, DOWN] = 10.0
    good = _net(w1, [edge, -edge], w2, [0.0, -100.0, 0.0, -100.0], d)

    def always(action):
        b2 = np.full(a, -100.0)
        b2[action] = 0.0
        return _net(np.zeros((d, 2)), np.zeros(2), np.zeros((2, a)), b2, d)

    nets = [always(LEFT), good, always(UP)]
    q = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *nets)
    return {"q": q, "g": good, BCQ: good, "tau": jnp.float32(0.0)}  # tau 0: all admitted


def _per_agent(env, params, ctl, trials=64):
    res = run_trials(env, params, ctl, jax.random.PRNGKey(11), trials, env.max_steps)
    return float(np.asarray(res.success).mean())


def _train(env, params, beh, cfg, episodes: int, p: float = 0.5):
    init, run_chunk = make_mbmarl(env, params, cfg)
    run_chunk = jax.jit(run_chunk)
    inputs = RunInputs(beh, jnp.float32(p))
    carry = init(jax.random.PRNGKey(3), inputs)
    untrained = carry.sel.params
    for keys in jax.random.split(jax.random.PRNGKey(4), (episodes // 50, 50)):
        carry, _ = run_chunk(carry, keys, inputs)
    return untrained, carry.sel.params


def _only(beh, k):
    """The behavior set of behavior ``k`` alone."""
    return {**beh, "q": jax.tree_util.tree_map(lambda x: x[k:k + 1], beh["q"])}


def test_the_selector_learns_to_pick_the_one_behavior_that_finds_the_source():
    env = GridEnv(num_agents=2, size=8, max_steps=30)
    params, beh = env.default_params(), planted(env)
    p = 0.5
    # one pick per episode: choosing a behavior is the whole decision (a contextual bandit)
    cfg = SelectorConfig(hidden=(16,), lr=3e-3, batch_size=16, buffer_size=2000,
                         target_every=20, switch_interval=env.max_steps, eps_decay=0.01)
    # the planted behaviors are what they claim: only behavior 1 finds the goal
    alone = [_per_agent(env, params, random_switch_controller(_only(beh, k), 2))
             for k in range(3)]
    assert alone[1] == 1.0 and alone[0] == alone[2] == 0.0
    untrained, trained = _train(env, params, beh, cfg, 150)
    before = _per_agent(env, params, mbmarl_controller(untrained, beh, cfg, p))
    learned = _per_agent(env, params, mbmarl_controller(trained, beh, cfg, p))
    random = _per_agent(env, params, random_switch_controller(beh, cfg.switch_interval))
    assert before < 0.5 and random < 0.5, (before, random)
    assert learned >= 0.95, (before, random, learned)


@pytest.mark.slow
def test_picking_every_two_steps_it_learns_the_reward_not_the_source():
    """The grid pays 1 / (d + 1) for every move and ends the episode at the goal, so at the
    paper's gamma (0.95) hovering beside the goal for the whole episode is worth more than
    reaching it (30 steps at d = 1 pay 15; the goal pays 1). Composing its behaviors every 2
    steps, the selector learns exactly that: a higher return than the behavior that goes
    straight to the goal, and no success at all (measured here: 8.4 against 2.7 per agent,
    every agent 1 to 4 cells from the goal at the step limit). It learns; success is not what
    the grid's reward asks of it."""
    env = GridEnv(num_agents=2, size=8, max_steps=30)
    params, beh = env.default_params(), planted(env)
    cfg = SelectorConfig(hidden=(16,), lr=3e-3, batch_size=16, buffer_size=2000,
                         target_every=20, switch_interval=2, eps_decay=0.005)
    _, trained = _train(env, params, beh, cfg, 300)

    def run(ctl):
        res = run_trials(env, params, ctl, jax.random.PRNGKey(11), 64, env.max_steps)
        return float(np.asarray(res.success).mean()), float(np.asarray(res.returns).mean())

    success, ret = run(mbmarl_controller(trained, beh, cfg, 0.5))
    straight_success, straight = run(random_switch_controller(_only(beh, 1), 2))
    assert straight_success == 1.0 and success < 0.1
    assert ret > straight + 2.0, (ret, straight)


def _always(env, action):
    """A Q-network (with G admitting every move at tau 0) that always takes ``action``."""
    d, a = env.obs_dim, env.num_actions
    b2 = np.full(a, -100.0)
    b2[action] = 0.0
    return _net(np.zeros((d, 2)), np.zeros(2), np.zeros((2, a)), b2, d)


@pytest.mark.slow
def test_the_selector_learns_to_pick_gradient_ascent_among_registered_candidates(small_field):
    """Issue 35's candidates through the config (``selector.behaviors``): the random walk,
    gradient ascent and plain BCQ planted as a walk into the wall (always move 0), on a small
    smooth plume where gradient ascent finds the source (0.98 per agent here in 20 steps, the
    walk 0.22, the wall-walker 0.09). One pick per episode, as above."""
    from mbmarl.envs import PlumeEnv

    env = PlumeEnv(small_field, num_agents=2, max_steps=20)
    params = env.default_params()
    wall = _always(env, 0)
    beh = {"q": jax.tree_util.tree_map(lambda x: x[None], wall), "g": wall, BCQ: wall,
           "tau": jnp.float32(0.0)}
    cfg = SelectorConfig(hidden=(16,), lr=3e-3, batch_size=16, buffer_size=2000,
                         target_every=20, switch_interval=env.max_steps, eps_decay=0.01,
                         behaviors=(RANDOM, GRADIENT, BCQ))
    untrained, trained = _train(env, params, beh, cfg, 150)

    def run(sel):
        ctl = mbmarl_controller(sel, beh, cfg, 0.5, env=env)
        res = run_trials(env, params, ctl, jax.random.PRNGKey(11), 64, env.max_steps, "views")
        picks = np.asarray(res.metrics["views"]["behavior"])  # [trials, T, agents]
        return float(np.asarray(res.success).mean()), float((picks == 1).mean())

    alone = _per_agent(env, params, random_switch_controller(
        beh, env.max_steps, candidate_set((GRADIENT,), beh, 0.5, env)))
    before, before_share = run(untrained)
    learned, share = run(trained)
    assert share >= 0.8 and learned >= 0.9 * alone, (before, before_share, learned, share, alone)
