"""The evaluation protocol (greedy and with a small exploration, per-agent and any-agent success,
revisits) and MBMARL's ablations (random switching, the single best behavior)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos import registry
from mbmarl.algos.registry import BCQ
from mbmarl.algos.switching import best_behavior_controller, random_switch_controller
from mbmarl.core.rollout import Controller, run_trials, with_exploration
from mbmarl.envs.grid import GridEnv


def constant(action: int) -> Controller:
    return Controller(lambda k, o: (),
                      lambda k, s, o: (jnp.full(o.shape[0], action, jnp.int32), s))


def alternating() -> Controller:
    """Right, left, right, ...: a 2-cycle from the first step."""
    return Controller(lambda k, o: jnp.zeros((), jnp.int32),
                      lambda k, t, o: (jnp.full(o.shape[0], t % 2, jnp.int32), t + 1))


@pytest.fixture(scope="module")
def grid():
    return GridEnv(num_agents=3, size=12, max_steps=40)


def test_zero_exploration_is_the_controller_itself():
    c = constant(2)
    assert with_exploration(c, 0.0, 4) is c


def test_exploration_replaces_about_epsilon_of_the_actions():
    c = with_exploration(constant(2), 0.2, 4)
    obs = jnp.zeros((1000, 3))
    acts, _ = c.act(jax.random.PRNGKey(0), (), obs)
    acts = np.asarray(acts)
    changed = (acts != 2).mean()
    assert 0.2 * 0.75 - 0.04 < changed < 0.2 * 0.75 + 0.04  # a uniform draw may be 2 again
    assert set(np.unique(acts)) == {0, 1, 2, 3}
    everything = np.asarray(with_exploration(constant(2), 1.0, 4).act(
        jax.random.PRNGKey(1), (), obs)[0])
    np.testing.assert_allclose(np.bincount(everything, minlength=4) / 1000, 0.25, atol=0.05)


def random_walk() -> Controller:
    """Draws its moves from its key: a greedy run that gets another key moves elsewhere."""
    return Controller(lambda k, o: (),
                      lambda k, s, o: (jax.random.randint(k, (o.shape[0],), 0, 4), s))


def test_greedy_and_explored_trials_are_one_program_and_greedy_draws_are_the_controllers(grid):
    """A traced epsilon: epsilon 0 flies what the bare controller flies (its own draws, so
    the same moves), epsilon 0.3 other moves from the same starts, both from one compile."""
    from mbmarl.core.rollout import run_seed_trials

    params = grid.default_params()
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(2)])
    factory = _Walks()
    before = run_seed_trials._cache_size()
    greedy = run_seed_trials(grid, params, factory, jnp.zeros(2), keys, 3, 40, jnp.float32(0.0))
    wild = run_seed_trials(grid, params, factory, jnp.zeros(2), keys, 3, 40, jnp.float32(0.3))
    assert run_seed_trials._cache_size() == before + 1
    for i in range(2):
        bare = run_trials(grid, params, random_walk(), keys[i], 3, 40)
        np.testing.assert_array_equal(np.asarray(greedy.steps[i]), np.asarray(bare.steps))
        for k, v in bare.metrics.items():
            np.testing.assert_array_equal(np.asarray(greedy.metrics[k][i]), np.asarray(v))
    assert not np.array_equal(np.asarray(greedy.metrics["revisit_fraction"]),
                              np.asarray(wild.metrics["revisit_fraction"]))


class _Walks:
    """A hashable factory (one compile per factory) of the random walk."""

    def __call__(self, tree):
        return random_walk()

    def __hash__(self):
        return 7

    def __eq__(self, other):
        return isinstance(other, _Walks)


def test_revisits_count_loops_and_not_straight_lines(grid):
    params = grid.default_params()
    key = jax.random.PRNGKey(3)
    loop = run_trials(grid, params, alternating(), key, 8, 40)
    # each agent's first step is new, then every step goes back to the cell before
    steps = np.asarray(loop.steps).sum(axis=1)
    want = (steps - 3) / steps  # 3 agents, one new step each
    np.testing.assert_allclose(np.asarray(loop.metrics["revisit_fraction"]), want, rtol=1e-5)
    # straight down: new cells, until the move into the wall, which stays put and ends it
    straight = run_trials(grid, params, constant(2), key, 8, 40)
    steps = np.asarray(straight.steps).sum(axis=1)
    np.testing.assert_allclose(np.asarray(straight.metrics["revisit_fraction"]), 3 / steps,
                               rtol=1e-5)


def test_exploration_keeps_the_starts(grid):
    params = grid.default_params()
    key = jax.random.PRNGKey(5)
    a = run_trials(grid, params, constant(0), key, 6, 40, True)
    b = run_trials(grid, params, with_exploration(constant(0), 0.5, 4), key, 6, 40, True)
    np.testing.assert_array_equal(np.asarray(a.trajectory[:, 0]), np.asarray(b.trajectory[:, 0]))


def _behaviors(nb: int):
    """Behavior b always takes action b (a Q-network with only biases), G admits everything."""
    q = {"scale": jnp.ones(3), "layers": [
        {"w": jnp.zeros((nb, 3, 4)), "b": jax.nn.one_hot(jnp.arange(nb) % 4, 4) * 10.0}]}
    g = {"scale": jnp.ones(3), "layers": [{"w": jnp.zeros((3, 4)), "b": jnp.zeros(4)}]}
    return {"q": q, "g": g, BCQ: jax.tree_util.tree_map(lambda x: x[0], q),
            "tau": jnp.float32(0.3), "score": jnp.array([0.1, 5.0, -3.0][:nb])}


def test_random_switching_holds_a_behavior_for_the_interval():
    beh = _behaviors(3)
    ctl = random_switch_controller(beh, 4)
    obs = jnp.zeros((5, 3))
    cs = ctl.init(jax.random.PRNGKey(0), obs)
    seq = []
    for t in range(16):
        acts, cs = ctl.act(jax.random.PRNGKey(100 + t), cs, obs)
        seq.append(np.asarray(acts))
    seq = np.array(seq)  # [16, 5]
    # the pick at reset acts for steps 0..4, then one every 4 steps (as the trained selectors)
    for lo, hi in ((0, 4), (4, 8), (8, 12), (12, 16)):
        assert (seq[lo:hi] == seq[lo]).all()
    assert len({tuple(r) for r in seq[::4]}) > 1
    assert set(np.unique(seq)) <= {0, 1, 2}


def test_best_behavior_is_the_highest_score_on_every_agent():
    beh = _behaviors(3)
    ctl = best_behavior_controller(beh)
    obs = jnp.zeros((4, 3))
    acts, _ = ctl.act(jax.random.PRNGKey(0), ctl.init(jax.random.PRNGKey(0), obs), obs)
    assert np.asarray(acts).tolist() == [1, 1, 1, 1]


def test_ablations_borrow_mbmarl_section_and_are_not_default():
    rs = registry.get(registry.RANDOM_SWITCH)
    assert rs.borrows and rs.config_section == "selector" and not rs.default
    assert not registry.get(registry.BEST_BEHAVIOR).default
    assert "selector" in registry.sections()
    with pytest.raises(ValueError, match="no algorithm owns"):
        registry.register(registry.Algorithm("x", "x", rs.controller, config=dict,
                                             section="nowhere", borrows=True))
