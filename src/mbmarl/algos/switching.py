"""MBMARL's ablations (what the learned selector is measured against): the same behaviors,
switched without learning.

- ``random-switch``: every ``switch_interval`` steps each agent picks a behavior uniformly at
  random (the trained selector at epsilon = 1, without the network or the link);
- ``best-behavior``: every agent acts with the one behavior the filter scored highest, all
  episode (a single behavior, chosen offline).

Both read MBMARL's ``[selector]`` section (``borrows``), so they switch at the same interval
and a sweep over it moves them together. Neither trains: their online episodes only measure.
Random switching picks among the selector's candidates (``selector.behaviors``, ours: issue 35;
each candidate keeps its own state, as in :mod:`mbmarl.algos.candidates`), so it talks over the
link where a candidate does (``"comm"``); ``best-behavior`` stays with the BCQ behaviors (the
filter's score ranks those only).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mbmarl.algos import registry
from mbmarl.algos.candidates import CandidateSet, candidate_set, pick
from mbmarl.algos.registry import Algorithm
from mbmarl.algos.selector import (
    RUNTIME,
    SelectorConfig,
    behavior_actions,
    candidates_of,
    label,
    settings_of,
)
from mbmarl.core.rollout import Controller


def random_switch_controller(beh: dict, switch_interval,
                             candidates: CandidateSet | None = None) -> Controller:
    """Uniform picks among ``candidates`` (default: the BCQ behaviors of ``beh``); its state:
    (picks, steps, started, the candidates' states)."""
    candidates = candidates or candidate_set(beh=beh)
    nb = candidates.size

    def init(key, obs):
        b = jax.random.randint(key, (obs.shape[0],), 0, nb)
        return b, jnp.zeros((), jnp.int32), jnp.zeros((), bool), candidates.init(key, obs)

    def act(key, cs, obs):
        b, t, started, states = cs  # the same timing as the trained selectors: a pick at
        t = t + started.astype(jnp.int32)  # reset, then one after every switch_interval steps
        switch = started & (t % switch_interval == 0)
        b = jnp.where(switch, jax.random.randint(key, b.shape, 0, nb), b)
        acts, states = candidates.act(key, states, obs)  # every candidate, every step
        return pick(acts, b), (b, t, jnp.ones((), bool), states)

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
        no_bundle="an ablation of MBMARL: no robot runtime switches at random yet",
        summary="MBMARL's behaviors switched uniformly at random every switch interval (ablation)",
        config=SelectorConfig,
        section="selector",
        borrows=True,
        needs=frozenset({"behaviors", "comm"}),  # "comm": for the candidates that talk
        default=False,
        runtime=RUNTIME,
        label=lambda cfg: label("random switching", cfg),
        controller=lambda params, inputs, cfg, env: random_switch_controller(
            inputs.behaviors, settings_of(cfg, inputs)["switch_interval"],
            candidates_of(cfg or SelectorConfig(), inputs.behaviors, inputs.loss(), env),
        ),
    ),
    Algorithm(
        name=registry.BEST_BEHAVIOR,
        no_bundle="an ablation of MBMARL: no robot runtime flies one behavior alone yet",
        summary="the single behavior the filter scored highest, on every agent (ablation)",
        needs=frozenset({"behaviors"}),
        default=False,
        controller=lambda params, inputs, cfg, env: best_behavior_controller(inputs.behaviors),
    ),
]
