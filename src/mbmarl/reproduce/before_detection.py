"""The before-detection study (``mbmarl reproduce --study before-detection``, issue 34): does
casting before the first detection, where the infotactic move would read nothing new
(``infotaxis.before_detection = idle-cast``), remove the default searcher's whole-team failures
on plumes nothing was tuned on, at no cost where it already works? Planned first:
``results/before-detection/PLAN.md``, which :mod:`mbmarl.reproduce.before_detection_report`
rules by.

Worlds: family P, the 8 held-out fields of a new family (``results/before-detection/family``,
family seed 99, made by ``results/before-detection/make_fields.sh``); family N, the default
field, plume-b and survey-c; and, reported apart, the generalist study's 8 held-out fields
(1-4 and 7 were tuning fields of the choice). Per seed and world two cells on the same starts:
``searchers`` (idle-cast and gradient ascent) and ``default`` (the searcher as it is). Nothing
trains: one "online" episode, then the protocol (greedy and with epsilon 0.05), :data:`TRIALS`
trials, 4 agents, p 0.5.
"""

from __future__ import annotations

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.reproduce import generalist
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config
from mbmarl.support.errors import InputError

FIRST_SEED = 800
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
RESERVED = range(800, 810)
TRIALS = 8  # a failure is a whole-trial event: 4 trials resolve only quarters
ROOT = "results/before-detection"
IDLE_CAST = {"before_detection": "idle-cast"}
PRIMARY = {f"new held-out {i}": {"env": "plume",
                                 "field": f"{ROOT}/family/heldout/field_{i:03d}.npz"}
           for i in range(8)}
NO_HARM = {"default field": {"env": "plume"}, "plume-b": generalist.WORLDS["plume-b"],
           "survey-c": generalist.WORLDS["survey-c"]}
# the choice was made on held-out 1-4 and 7 (docs/worlds.md): reported, never tested
TUNED_ON = (1, 2, 3, 4, 7)
SECONDARY = {f"held-out {i}": generalist.WORLDS[f"held-out {i}"] for i in range(8)}
WORLDS = {**PRIMARY, **NO_HARM, **SECONDARY}


def check_seeds(seeds) -> None:
    """Only the plan's seeds (800-809): every other range belongs to a study or to tuning."""
    bad = sorted(s for s in seeds if s not in RESERVED)
    if bad:
        raise InputError(f"seeds {bad[:5]}{'...' if len(bad) > 5 else ''} are not the "
                          f"before-detection plan's (800-809): it starts at seed {FIRST_SEED}, "
                          f"at most {len(RESERVED)} seeds")


def _cells(scale, seeds, world: dict, algorithms, **more) -> list[Cell]:
    cfg = config(scale, algorithms=algorithms, eval_trials=TRIALS, online_episodes=1,
                 **({"field": world["field"]} if "field" in world else {}), **more)
    return [Cell("run", cfg, s, {}) for s in seeds]


def searchers(scale, seeds):
    """idle-cast and gradient ascent in every world."""
    return {w: _cells(scale, seeds, d, [INFOTAXIS, GRADIENT], infotaxis=IDLE_CAST)
            for w, d in WORLDS.items()}


def default(scale, seeds):
    """The searcher as it is (``before_detection = infotaxis``) on the same starts."""
    return {w: _cells(scale, seeds, d, [INFOTAXIS]) for w, d in WORLDS.items()}


EXPERIMENTS = {
    "searchers": ("idle-cast infotaxis and gradient ascent in every world", searchers),
    "default": ("the default searcher in every world", default),
}
