"""Gradient ascent where the plume model fits an agent's readings badly (on_misfit)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_infotaxis import _fly

from mbmarl.algos import misfit as mf
from mbmarl.algos import plume_marginal as pm
from mbmarl.algos.gradient import RETURN, gradient_ascent
from mbmarl.algos.infotaxis import InfotaxisConfig, build_model, infotaxis_controller
from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.envs import PlumeEnv
from mbmarl.support.errors import InputError

TINY = InfotaxisConfig(hypotheses=4, belief_coarsening=1.0)


def _fit(zeros, hits, ratio):
    f = pm.fit_empty(len(zeros))
    return f._replace(zeros=jnp.asarray(zeros, jnp.float32), hits=jnp.asarray(hits, jnp.float32),
                      ratio=jnp.asarray(ratio, jnp.float32))


def test_gradient_moves_only_where_enough_readings_fit_badly():
    obs = jnp.array([[0.0, 0, 0, 0.5], [2, 0, 0, 0.1], [4, 0, 0, 0.0], [6, 0, 0, 0.2]])
    rule = mf.Misfit(below=-0.1, after=10)
    # per reading: -1 (bad, 20 readings), -1 (bad, 5 readings: too few), +1 (good), none
    fit = _fit([10, 3, 10, 0], [10, 2, 10, 0], [-20.0, -5.0, 20.0, 0.0])
    shadow = mf.init(6, jax.random.PRNGKey(0), obs)
    acts = jnp.array([5, 5, 5, 5], jnp.int32)
    key = jax.random.PRNGKey(3)
    taken, nxt = mf.fall_back(rule, 6, key, fit, shadow, obs, acts)
    g_acts, g_next = gradient_ascent(6).act(key, shadow, obs)
    assert np.asarray(mf.misfit(rule, fit)).tolist() == [True, False, False, False]
    assert int(taken[0]) == int(g_acts[0]) and np.asarray(taken[1:]).tolist() == [5, 5, 5]
    # the shadow goes on where it moved the agent, and starts over where infotaxis did
    assert int(nxt.mode[0]) == int(g_next.mode[0])
    assert np.asarray(nxt.mode[1:]).tolist() == [RETURN] * 3
    assert np.asarray(nxt.last_action).tolist() == np.asarray(taken).tolist()
    assert np.allclose(nxt.anchor_c[1:], obs[1:, 3]) and not np.asarray(nxt.tried[1:]).any()


def _actions(env, cfg, steps=25):
    """Per step: the actions, the controller state after and before, the observation, the
    act key (test_infotaxis's flight)."""
    key = jax.random.PRNGKey(4)
    ctl = infotaxis_controller(build_model(env, cfg), 0.5)
    flight = _fly(env, ctl, key, steps)
    before = [ctl.init(key, flight[0][0])] + [cs for _, _, cs in flight[:-1]]
    return [(np.asarray(a), cs, b, obs, jax.random.split(jax.random.fold_in(key, t))[0])
            for t, ((obs, a, cs), b) in enumerate(zip(flight, before, strict=True))]


def test_a_fallback_that_never_triggers_is_the_searcher_exactly(small_field):
    env = PlumeEnv(small_field, num_agents=2, max_steps=40)
    plain = _actions(env, TINY)
    never = _actions(env, dataclasses.replace(TINY, on_misfit=GRADIENT, misfit_below=-1e9))
    always = _actions(env, dataclasses.replace(TINY, on_misfit=GRADIENT, misfit_below=1e9,
                                               misfit_after=1))
    assert all((a[0] == b[0]).all() for a, b in zip(plain, never, strict=True))
    rule = gradient_ascent(env.num_actions)
    for a, _, before, obs, k_act in always:  # every move is gradient ascent's, from its state
        k_tie = jax.random.split(k_act)[1]
        g, _ = rule.act(jax.random.fold_in(k_tie, 2), before.shadow, obs)
        assert (np.asarray(g) == a).all()
    assert any(int(m) != RETURN for _, cs, *_ in always for m in np.asarray(cs.shadow.mode))
    assert any((a[0] != b[0]).any() for a, b in zip(plain, always, strict=True))


def test_the_fallback_needs_the_model_fit_and_has_no_robot_runtime(small_field):
    from mbmarl.algos.infotaxis import _label

    assert _label(dataclasses.replace(TINY, on_misfit=GRADIENT)).endswith(f"{GRADIENT} on misfit")
    assert _label(TINY) == f"space-aware {INFOTAXIS}"
    with pytest.raises(InputError, match="on_misfit"):
        InfotaxisConfig(on_misfit=GRADIENT, amplitude="prior").validate()
    with pytest.raises(InputError, match="misfit_below"):
        InfotaxisConfig(misfit_below=float("nan")).validate()
    from mbmarl.deploy.planner_export import planner_constants

    env = PlumeEnv(small_field, num_agents=1, max_steps=10)
    with pytest.raises(InputError, match="no robot runtime"):
        planner_constants(env, dataclasses.replace(TINY, on_misfit=GRADIENT))
