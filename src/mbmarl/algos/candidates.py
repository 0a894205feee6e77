"""Ours (issue 35): what a behavior selector chooses among, its *candidates*.

The paper's selector switches among the BCQ behaviors of phase 2 (the filtered set); that is
the default, ``selector.behaviors = ["behaviors"]``, and gives exactly the actions of before.
Any registered controller that acts per agent may be a candidate beside them or instead of them
(``selector.behaviors = ["gradient", "infotaxis"]``): plain BCQ, gradient ascent, the random
walk, infotaxis (its inferred form is the default of ``[infotaxis]``). The selector's inputs,
interval, lossy link and learning are the paper's; only the set it picks from changes.

- ``"behaviors"`` stands for the n BCQ behaviors and takes n selector outputs (ids 0..n-1 where
  it is listed first); every other name takes one, in the order listed.
- Each candidate is its own controller with its own state, all made at reset. **Every
  candidate acts at every step**, whichever one an agent follows, and agent i takes the action
  of the candidate its selector picked: a belief keeps fusing readings while another candidate
  acts, and a candidate taken up again continues from its own state. This costs the sum of
  the candidates' costs per step (under ``jit`` and ``vmap`` a per-agent choice computes every
  branch anyway; infotaxis dominates at about 100 times gradient ascent). A candidate reads
  the true observations, so what it builds from them (infotaxis's belief, positions) is exact;
  what it keeps of its own last move (gradient ascent's probe direction) assumes the agent
  made that move, which it did not while another candidate acted.
- A candidate that talks (infotaxis) keeps its own link with the run's p, its messages drawn
  apart from the selector's (one radio would lose the same messages).
- Its section is the run's (``[infotaxis]``: :meth:`SelectorConfig.with_sections`), its
  default outside a run. Its random stream is ``fold_in(key, j)`` of the selector's step key
  (j: its place among the candidates with state), so the selector's own draws are unchanged.

The capability (:attr:`mbmarl.algos.registry.Algorithm.acts_per_agent`) says that each agent's
action is its own decision, so one agent can follow a candidate while the others do not. A
candidate that learns online would need its trained parameters, which the selector is not
given yet: refused, like the selectors themselves (a selector is not its own candidate).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbmarl.algos import registry
from mbmarl.algos.bcq import bcq_act
from mbmarl.core.inputs import RunInputs
from mbmarl.support.errors import InputError

BEHAVIORS = "behaviors"  # the n BCQ behaviors of phase 2, the paper's candidates
DEFAULT = (BEHAVIORS,)
KEY = "selector.behaviors"


def num_behaviors(beh: dict) -> int:
    return int(jax.tree_util.tree_leaves(beh["q"])[0].shape[0])


def bcq_actions(beh: dict, obs):
    """``[n_behaviors, n]``: every BCQ behavior's action (eq. 1) for every agent."""
    return jax.vmap(lambda q: bcq_act(q, beh["g"], obs, beh["tau"]))(beh["q"])


def pick(acts, b):
    """Agent i takes row ``b[i]`` of ``acts [K, n]``."""
    return jnp.take_along_axis(acts, b[None, :], axis=0)[0]


def eligible() -> list[str]:
    """The names a candidate list may hold."""
    return [BEHAVIORS, *(a.name for a in registry.algorithms()
                         if a.acts_per_agent and not a.learns_online)]


def check(names) -> None:
    """One line for a list no selector can pick from: empty, a name twice, a name that is not a
    registered controller, one that cannot act per agent or that learns online."""
    names = tuple(names)
    if not names:
        raise InputError(f"{KEY} is empty: name at least one candidate (choose from "
                          f"{', '.join(eligible())})")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"{KEY} names {', '.join(map(repr, twice))} more than once")
    for name in names:
        if name == BEHAVIORS:
            continue
        if name not in registry.names():
            raise InputError(f"{KEY}: {name!r} is not a registered controller (choose from "
                              f"{', '.join(eligible())})")
        algo = registry.get(name)
        if not algo.acts_per_agent:
            raise InputError(f"{KEY}: {name!r} cannot act per agent, so a selector cannot "
                              f"give it to one agent alone (choose from {', '.join(eligible())})")
        if algo.learns_online:
            raise InputError(f"{KEY}: {name!r} learns online; a selector cannot take a "
                              "trained candidate yet (choose from " + ", ".join(eligible()) + ")")


def needs(names) -> frozenset:
    """What the candidates need of the world and the run (a union of their records')."""
    out = set()
    for name in names:
        out |= {"behaviors"} if name == BEHAVIORS else set(registry.get(name).needs)
    return frozenset(out)


def check_world(names, capabilities) -> None:
    """Every candidate can search this environment (one line naming what one lacks)."""
    for name in names:
        if name == BEHAVIORS:
            continue
        missing = registry.get(name).missing(capabilities)
        if missing:
            raise InputError(f"{KEY}: candidate {name!r} needs {', '.join(missing)}, which "
                              "this environment does not offer")


def count(names, beh=None) -> int:
    """The number of selector outputs: n per ``"behaviors"``, one per other candidate."""
    return sum(num_behaviors(beh) if n == BEHAVIORS else 1 for n in names)


def sequential(names) -> bool:
    """A candidate evaluates one trial after another (its record's ``sequential``)."""
    return any(n != BEHAVIORS and registry.get(n).sequential for n in names)


class CandidateSet(NamedTuple):
    labels: tuple[str, ...]  # one per selector output ("behavior 0", ..., "gradient")
    init: Callable  # (key, obs) -> states: one per candidate with state, in order
    act: Callable  # (key, states, obs) -> (actions [K, n], states)

    @property
    def size(self) -> int:
        return len(self.labels)


def candidate_set(names=DEFAULT, beh=None, p=None, env=None, sections=()) -> CandidateSet:
    """The candidates ``names`` as one set: ``beh`` is ``BehaviorSet.arrays()`` (for
    ``"behaviors"`` and candidates that need it), ``p`` the link's message loss for those that
    talk, ``env`` the environment (static facts), ``sections`` ``((name, its section), ...)``
    (a candidate not there acts with its section's defaults)."""
    names = tuple(names)
    check(names)
    given = dict(sections)
    labels, parts = [], []  # parts: None for the BCQ block, else a Controller
    for name in names:
        if name == BEHAVIORS:
            if beh is None:
                raise InputError(f"{KEY}: {BEHAVIORS!r} needs a behavior set")
            labels += [f"behavior {i}" for i in range(num_behaviors(beh))]
            parts.append(None)
            continue
        if env is None:
            raise InputError(f"{KEY}: candidate {name!r} needs the environment")
        algo = registry.get(name)
        section = given.get(name, algo.config() if algo.config is not None else None)
        inputs = RunInputs(behaviors=beh if "behaviors" in algo.needs else None,
                           comm_loss=p if "comm" in algo.needs else None)
        labels.append(name)
        parts.append(algo.controller(None, inputs, section, env))
    stateful = [c for c in parts if c is not None]

    def init(key, obs):
        return tuple(c.init(jax.random.fold_in(key, j), obs) for j, c in enumerate(stateful))

    def act(key, states, obs):
        acts, new, j = [], [], 0
        for c in parts:
            if c is None:
                acts.append(bcq_actions(beh, obs))
                continue
            a, s = c.act(jax.random.fold_in(key, j), states[j], obs)
            acts.append(jnp.asarray(a, jnp.int32)[None])
            new.append(s)
            j += 1
        return (acts[0] if len(acts) == 1 else jnp.concatenate(acts, axis=0)), tuple(new)

    return CandidateSet(tuple(labels), init, act)
