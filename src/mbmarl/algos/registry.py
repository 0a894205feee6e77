"""The algorithm registry: one record per algorithm, the only place the pipeline learns names.

A record says what the algorithm needs and how to build it:

- ``config``: its config dataclass, a section ``[<section>]`` of the run config (default: the
  algorithm's name); ``None`` for an algorithm without options;
- ``needs``: ``"behaviors"`` (phases 1-2 must run first; its inputs get ``behaviors``),
  ``"comm"`` (it talks over the lossy link; its inputs get ``comm_loss``, a runtime value),
  ``"concentration"`` (the environment must offer a concentration reading), ``"one-field"``
  (it must be one known field, not a bank drawn from per episode: a belief over its map),
  ``"hits"`` (OTTO's source-tracking world: the readings are Poisson hits of a known model);
- ``make_trainer(env, env_params, cfg) -> (init(key, inputs), run_chunk(carry, keys, inputs))``
  for an algorithm that learns online (``None`` otherwise), and ``params(carry)``: the trained
  parameters that are saved;
- ``controller(params, inputs, cfg, env) -> Controller``: how it acts for evaluation
  (``params`` is ``None`` for an algorithm that does not learn online; ``env`` for static
  facts such as the number of actions);
- ``default``: part of ``mbmarl run`` when the config names no algorithms;
- ``label(section) -> str``: how tables name it with its main setting (default: its name);
- ``shortcuts``: fields of its section that ``mbmarl run`` offers as flags (``--switch-interval``);
- ``borrows``: it reads the section of the algorithm that owns it instead of its own (the
  ablations of MBMARL read ``[selector]``, so they switch at the same interval);
- ``runtime``: fields of its section that the trainer and controller read from
  ``inputs.settings`` (one value per seed, traced) instead of compiling them in, so a sweep
  over them (switch interval, epsilon schedule) is one compiled program with cells on the seed
  axis; the message-loss probability of ``"comm"`` is always such a value.

``inputs`` is a :class:`mbmarl.core.inputs.RunInputs` holding only what ``needs`` asks for,
each field a pytree (with a leading seed axis where seeds are vmapped). Adding an algorithm:
one file that defines its record and one entry in :data:`BUILTIN`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from mbmarl.support.errors import InputError

# the built-in algorithms' names, written once on the ground floor (re-exported here)
from mbmarl.support.names import (  # noqa: F401
    BCQ,
    BELIEF_INPUT,
    BELIEF_VALUE,
    BEST_BEHAVIOR,
    GRADIENT,
    INFOTAXIS,
    MAAC,
    MBMARL,
    RANDOM,
    RANDOM_SWITCH,
    RECURRENT,
    REINFORCE,
    TRACKING_INFOTAXIS,
)

NEEDS = frozenset({"behaviors", "comm", "concentration", "one-field", "hits"})
# what an environment may offer; "hits": OTTO's source-tracking world (position, Poisson hits)
CAPABILITIES = frozenset({"concentration", "one-field", "hits"})
# built-ins whose every agent decides its own action, so one agent may follow it while the
# others do not: what a behavior selector may pick per agent (``Algorithm.acts_per_agent``)
PER_AGENT = frozenset({BCQ, BEST_BEHAVIOR, GRADIENT, RANDOM, INFOTAXIS, MAAC, REINFORCE,
                       RECURRENT, BELIEF_INPUT})


BUNDLES = (None, "mbmarl", "policy", "planner", "actor")  # what ``Algorithm.bundle`` may name

# modules whose ``ALGORITHMS`` list holds their records, in the order tables show them
BUILTIN = (
    "mbmarl.algos.selector",
    "mbmarl.algos.bcq",
    "mbmarl.algos.maac",
    "mbmarl.algos.reinforce",
    "mbmarl.algos.gradient",
    "mbmarl.algos.switching",
    "mbmarl.algos.infotaxis",
    "mbmarl.algos.recurrent",
    "mbmarl.algos.belief_input",
    "mbmarl.algos.tracking_infotaxis",
    "mbmarl.algos.belief_value",
)


@dataclass(frozen=True)
class Algorithm:
    name: str
    summary: str
    controller: Callable
    config: type | None = None
    section: str | None = None
    needs: frozenset = frozenset()
    make_trainer: Callable | None = None
    params: Callable | None = None
    default: bool = True
    label: Callable | None = None  # (its config section) -> the name tables show
    shortcuts: tuple[str, ...] = ()  # fields of its section offered as ``mbmarl run`` flags
    runtime: tuple[str, ...] = ()  # fields of its section given as runtime inputs.settings
    borrows: bool = False  # reads another algorithm's section (an ablation of that algorithm)
    memory: Callable | None = None  # (env, its section, trials) -> bytes its evaluation needs
    # evaluate trials one after another, each ending when it ends (a batch of vmapped trials
    # runs as long as its slowest; on a CPU a costly controller gains nothing from the batch)
    sequential: bool = False
    # each agent's action is its own decision, so a selector may give it to one agent alone
    # (a candidate of ``selector.behaviors``); None: a built-in's word in :data:`PER_AGENT`
    per_agent: bool | None = None
    # how it reaches a robot (``mbmarl export onnx``): the bundle it exports to, "mbmarl" (its
    # behaviors and selectors: mbmarl.deploy.bundle) or "policy" (one network with memory:
    # mbmarl.deploy.policy_bundle) or "planner" (a model-based searcher's rule and constants,
    # in the same bundle format: mbmarl.deploy.planner_export) or "actor" (each agent's own
    # network on its own state, the same format: mbmarl.deploy.actor_export); None, and
    # ``no_bundle`` says why it cannot (yet)
    bundle: str | None = None
    no_bundle: str = "its record names no bundle to export"

    def __post_init__(self):
        if not self.needs <= NEEDS:
            raise ValueError(f"{self.name}: unknown needs {sorted(self.needs - NEEDS)}")
        if self.bundle not in BUNDLES:
            raise ValueError(f"{self.name}: bundle must be one of {BUNDLES}, got {self.bundle!r}")
        if (self.make_trainer is None) != (self.params is None):
            raise ValueError(f"{self.name}: make_trainer and params come together")

    @property
    def acts_per_agent(self) -> bool:
        return self.name in PER_AGENT if self.per_agent is None else self.per_agent

    @property
    def learns_online(self) -> bool:
        return self.make_trainer is not None

    @property
    def standalone(self) -> bool:
        """Needs neither training nor behaviors (a model-based searcher, which may talk over
        the link): runs on its own."""
        return not self.learns_online and not self.needs - CAPABILITIES - {"comm"}

    @property
    def config_section(self) -> str | None:
        return None if self.config is None else (self.section or self.name)

    def missing(self, capabilities) -> list[str]:
        """What this algorithm needs of an environment that it lacks."""
        return sorted(self.needs & CAPABILITIES - set(capabilities))


_REGISTRY: dict[str, Algorithm] = {}
_loaded = False


def register(algo: Algorithm) -> Algorithm:
    _load()
    if algo.name in _REGISTRY:
        raise ValueError(f"algorithm {algo.name!r} is registered already")
    sections = {a.config_section for a in _REGISTRY.values() if not a.borrows} - {None}
    if algo.borrows and algo.config_section not in sections:
        raise ValueError(f"{algo.name} borrows section {algo.config_section!r}, which no "
                         "algorithm owns")
    if not algo.borrows and algo.config_section in sections:
        raise ValueError(f"config section {algo.config_section!r} is taken")
    _REGISTRY[algo.name] = algo
    return algo


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in BUILTIN:
        for algo in importlib.import_module(module).ALGORITHMS:
            _REGISTRY[algo.name] = algo


def names() -> tuple[str, ...]:
    _load()
    return tuple(_REGISTRY)


def algorithms() -> tuple[Algorithm, ...]:
    _load()
    return tuple(_REGISTRY.values())


def get(name: str) -> Algorithm:
    _load()
    if name not in _REGISTRY:
        raise InputError(f"unknown algorithm {name!r} (choose from {', '.join(_REGISTRY)})")
    return _REGISTRY[name]


def sections() -> dict[str, type]:
    """``{config section: config class}`` of every registered algorithm with options."""
    return {a.config_section: a.config for a in algorithms()
            if a.config is not None and not a.borrows}


def choose(requested: tuple[str, ...], capabilities, log=None) -> list[Algorithm]:
    """The algorithms a run trains and evaluates, checked against the environment before any
    work: explicitly requested ones the environment cannot serve are an error; from the default
    set they are dropped with a note."""
    if requested:
        chosen = [get(n) for n in dict.fromkeys(requested)]
        for a in chosen:
            if a.missing(capabilities):
                raise InputError(
                    f"algorithm {a.name!r} needs {', '.join(a.missing(capabilities))}, which "
                    "this environment does not offer"
                )
        return chosen
    chosen = []
    for a in algorithms():
        if not a.default:
            continue
        if a.missing(capabilities):
            if log:
                log(f"note: {a.name} left out: it needs {', '.join(a.missing(capabilities))}")
            continue
        chosen.append(a)
    return chosen
