"""Model-based searchers: density gradient-ascent tracking and a random walk.

Gradient ascent uses only the agent's own readings (its position and the concentration there):
no map, no source location, no other agents. An agent can only measure where it is, so it
estimates the gradient by probing, one axis direction at a time (compass / pattern search):

1. At an anchor point with reading c > 0 it moves one step in an untried direction (random
   order among the untried ones).
2. If the new reading is strictly higher, that point becomes the anchor and it keeps going in
   the same direction (momentum); the way back is marked tried.
3. Otherwise it steps back to the anchor, marks the direction tried, re-reads, and probes the
   next untried direction. A probe blocked by the boundary (position unchanged) needs no step back.
4. When every direction from the anchor has been tried without improvement, the anchor is a
   local maximum as far as the agent can tell: it starts probing all directions again, so it
   stays there (the trap the paper describes); it never climbs down on purpose.
5. Where it reads zero (below the sensor threshold) there is no gradient to follow: it casts,
   moving straight in a random direction and turning to a new random direction when blocked by
   the boundary, until it reads something, then climbs from there.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbmarl.algos import registry
from mbmarl.algos.registry import Algorithm
from mbmarl.core.rollout import Controller
from mbmarl.support.names import RANDOM

CAST, PROBE, RETURN = 0, 1, 2


class AscentState(NamedTuple):
    mode: jax.Array  # [n]
    last_action: jax.Array  # [n]
    anchor_c: jax.Array  # [n]
    tried: jax.Array  # [n, A] bool
    last_pos: jax.Array  # [n, 3]


def _random_choice(key, allowed):
    """One allowed index per row, uniformly; rows with nothing allowed pick uniformly."""
    g = jax.random.gumbel(key, allowed.shape)
    any_ok = allowed.any(axis=-1, keepdims=True)
    return jnp.argmax(jnp.where(allowed | ~any_ok, g, -jnp.inf), axis=-1).astype(jnp.int32)


@cache
def gradient_ascent(num_actions: int) -> Controller:
    def init(key, obs):
        n = obs.shape[0]
        return AscentState(
            mode=jnp.full(n, RETURN, jnp.int32),
            last_action=jnp.zeros(n, jnp.int32),
            anchor_c=obs[:, 3],
            tried=jnp.zeros((n, num_actions), bool),
            last_pos=obs[:, :3],
        )

    def act(key, s: AscentState, obs):
        k_choose, k_cast = jax.random.split(key)
        pos, c = obs[:, :3], obs[:, 3]
        blocked = jnp.all(pos == s.last_pos, axis=-1)
        onehot_last = jax.nn.one_hot(s.last_action, num_actions, dtype=bool)
        opposite = s.last_action ^ 1  # moves come in (+axis, -axis) pairs

        probing = s.mode == PROBE
        improved = probing & (c > s.anchor_c)
        probe_failed = probing & ~improved
        go_back = probe_failed & ~blocked
        casting = s.mode == CAST
        found_signal = casting & (c > 0)
        cast_on = casting & ~found_signal & ~blocked
        cast_turn = casting & ~found_signal & blocked
        choose = (s.mode == RETURN) | (probe_failed & blocked) | found_signal

        tried = jnp.where(probe_failed[:, None], s.tried | onehot_last, s.tried)
        tried = jnp.where(
            improved[:, None], jax.nn.one_hot(opposite, num_actions, dtype=bool), tried
        )
        tried = jnp.where(found_signal[:, None], False, tried)
        anchor_c = jnp.where(improved | (s.mode == RETURN) | found_signal, c, s.anchor_c)

        untried = ~tried
        exhausted = ~untried.any(axis=-1)
        trapped = choose & exhausted & (anchor_c > 0)
        tried = jnp.where(trapped[:, None], False, tried)
        pick = _random_choice(k_choose, ~tried)
        to_cast = choose & (anchor_c <= 0)
        turn = _random_choice(k_cast, ~onehot_last)

        action = jnp.select(
            [improved, go_back, to_cast | cast_turn, cast_on, choose],
            [s.last_action, opposite, turn, s.last_action, pick],
            s.last_action,
        )
        mode = jnp.select(
            [improved, go_back, to_cast | cast_turn | cast_on, choose],
            [PROBE, RETURN, CAST, PROBE],
            s.mode,
        ).astype(jnp.int32)
        return action, AscentState(mode, action, anchor_c, tried, pos)

    return Controller(init, act)


@cache
def random_walk(num_actions: int) -> Controller:
    def init(key, obs):
        return ()

    def act(key, s, obs):
        return jax.random.randint(key, (obs.shape[0],), 0, num_actions), s

    return Controller(init, act)


ALGORITHMS = [
    Algorithm(
        name=registry.GRADIENT,
        bundle="planner",  # mbmarl.deploy.gradient_runtime flies its rule in numpy
        summary="density gradient-ascent tracking on the agent's own readings (model-based)",
        needs=frozenset({"concentration"}),
        controller=lambda params, inputs, cfg, env: gradient_ascent(env.num_actions),
    ),
    Algorithm(
        name=RANDOM,
        no_bundle="it learns nothing to export (a robot draws its own moves)",
        summary="uniform random walk (a reference, not part of the main job)",
        default=False,
        controller=lambda params, inputs, cfg, env: random_walk(env.num_actions),
    ),
]
