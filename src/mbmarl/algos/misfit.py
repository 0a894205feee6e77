"""Ours (issue 34): what an inferred-plume searcher does where its model explains the readings
badly. Its model fit (nats per reading by which the belief predicted the agent's readings
better than readings with no place in them; :func:`plume_marginal.fit_per_reading`) is read
at every step; an agent whose fit, over at least ``after`` fused readings, lies below
``below`` takes gradient ascent's move on its own readings instead of the infotactic one.
The belief keeps fusing either way, so the agent returns to infotaxis once the fit recovers.

Gradient ascent runs beside the searcher as a shadow with its own state. Its rule assumes its
own last move was the one taken, so wherever infotaxis moved the agent the shadow starts over
from that step (a fresh probe from the reading there), as gradient ascent does when it begins.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbmarl.algos import plume_marginal as pm
from mbmarl.algos.gradient import RETURN, AscentState, gradient_ascent


class Misfit(NamedTuple):
    below: float  # nats per reading
    after: int  # fused readings before the fit is trusted


def init(num_actions: int, key, obs) -> AscentState:
    return gradient_ascent(num_actions).init(key, obs)


def misfit(rule: Misfit, fit: pm.Fit):
    """``[n]`` whether each agent's model fits its readings too badly to plan on (never for
    an agent with fewer than ``rule.after`` readings)."""
    enough = fit.zeros + fit.hits >= rule.after
    return enough & (pm.fit_per_reading(fit) < rule.below)  # NaN (no reading): False


def fall_back(rule: Misfit, num_actions: int, key, fit: pm.Fit, shadow: AscentState, obs,
              acts):
    """``(actions taken [n], the shadow's next state)``: gradient ascent's move where the
    model fits badly, ``acts`` (the infotactic ones) elsewhere."""
    g_acts, g_next = gradient_ascent(num_actions).act(key, shadow, obs)
    off = misfit(rule, fit)
    taken = jnp.where(off, g_acts, acts).astype(jnp.int32)
    n = obs.shape[0]
    restart = AscentState(jnp.full(n, RETURN, jnp.int32), taken, obs[:, 3],
                          jnp.zeros((n, num_actions), bool), obs[:, :3])
    keep = jax.tree_util.tree_map(
        lambda g, r: jnp.where(off.reshape((n,) + (1,) * (g.ndim - 1)), g, r), g_next, restart)
    return taken, keep
