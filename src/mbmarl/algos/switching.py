"""MBMARL's ablations (what the learned selector is measured against): the same behaviors,
switched without learning.

- ``random-switch``: every ``switch_interval`` steps each agent picks a behavior uniformly at
  random (the trained selector at epsilon = 1, without the network or the link);
- ``best-behavior``: every agent acts with the one behavior the filter scored highest, all
  episode (a single behavior, chosen offline).

Both read MBMARL's ``[selector]`` section (``borrows``), so they switch at the same interval
and a sweep over it moves them together. Neither trains: their online episodes only measure.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mbmarl.algos import registry
from mbmarl.algos.registry import Algorithm
from mbmarl.algos.selector import (
    RUNTIME,
    SelectorConfig,
    behavior_actions,
    num_behaviors,
    settings_of,
)
from mbmarl.core.rollout import Controller


def random_switch_controller(beh: dict, switch_interval) -> Controller:
    nb = num_behaviors(beh)

    def init(key, obs):
        b = jax.random.randint(key, (obs.shape[0],), 0, nb)
        return b, jnp.zeros((), jnp.int32), jnp.zeros((), bool)

    def act(key, cs, obs):
        b, t, started = cs  # the same timing as the trained selectors: a pick at reset, then
        t = t + started.astype(jnp.int32)  # one after every switch_interval steps
        switch = started & (t % switch_interval == 0)
        b = jnp.where(switch, jax.random.randint(key, b.shape, 0, nb), b)
        return behavior_actions(beh, b, obs), (b, t, jnp.ones((), bool))

    return Controller(init, act, lambda cs: {"behavior": cs[0]})  # a replay: each one's behavior


def best_behavior_controller(beh: dict) -> Controller:
    def init(key, obs):
        return jnp.full((obs.shape[0],), jnp.argmax(beh["score"]), jnp.int32)

    def act(key, b, obs):
        return behavior_actions(beh, b, obs), b

    return Controller(init, act)


ALGORITHMS = [
    Algorithm(
        name=registry.RANDOM_SWITCH,
        summary="MBMARL's behaviors switched uniformly at random every switch interval (ablation)",
        config=SelectorConfig,
        section="selector",
        borrows=True,
        needs=frozenset({"behaviors"}),
        default=False,
        runtime=RUNTIME,
        label=lambda cfg: f"random switching (interval {cfg.switch_interval})",
        controller=lambda params, inputs, cfg, env: random_switch_controller(
            inputs.behaviors, settings_of(cfg, inputs)["switch_interval"]
        ),
    ),
    Algorithm(
        name=registry.BEST_BEHAVIOR,
        summary="the single behavior the filter scored highest, on every agent (ablation)",
        needs=frozenset({"behaviors"}),
        default=False,
        controller=lambda params, inputs, cfg, env: best_behavior_controller(inputs.behaviors),
    ),
]
