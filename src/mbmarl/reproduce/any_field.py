"""The any-field study (``mbmarl reproduce --study any-field``, issue 34): the scale-free
searcher on every unseen plume, in the sensor's units. Planned first:
``results/any-field/PLAN.md`` (hypotheses, seeds, tests, correction), which
:mod:`mbmarl.reproduce.any_field_report` rules by.

Worlds: the generalist study's test worlds (8 held-out fields, 2 clouds, plume-b, survey-c),
plume-d and plume-e, and a new held-out family (``results/any-field/family``, a family seed no
choice was tuned on); each also with every concentration x 1000 and x 0.001
(``results/any-field/scaled``, made by ``results/any-field/make_fields.sh``). Nothing trains:
one "online" episode, then the protocol (greedy and with epsilon 0.05), :data:`TRIALS` trials
per seed and world, 4 agents, p 0.5; a run's evaluation starts depend only on the seed, the
world and the trials, so every controller of a world and seed starts alike.
"""

from __future__ import annotations

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.reproduce import generalist
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config
from mbmarl.support.errors import InputError

FIRST_SEED = 500
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
TUNING_SEEDS = range(0, 20)  # the searcher's choices were made on seed 5's starts (PLAN.md)
TRIALS = generalist.TRIALS
ROOT = "results/any-field"
NEW_HELD_OUT = 8
SCALES = {"x1000": 1000.0, "x0.001": 0.001}
WORLDS = {
    **generalist.WORLDS,
    "plume-d": {"env": "plume", "field": "results/unknown-plume/fields/plume-d.npz"},
    "plume-e": {"env": "plume", "field": "results/unknown-plume/fields/plume-e.npz"},
    **{f"new held-out {i}": {"env": "plume", "field": f"{ROOT}/family/heldout/field_{i:03d}.npz"}
       for i in range(NEW_HELD_OUT)},
}
# the held-out worlds the steps target is judged over (every field outside a training range)
HELD_OUT = [w for w in WORLDS if w.startswith(("held-out", "new held-out", "cloud"))]
TODAY = {"amplitude": "prior"}  # the searcher before issue 34
ORACLE = {"model": "fitted"}


def scaled_name(world: str, tag: str) -> str:
    return f"{world} {tag}"


def scaled_path(world: str, tag: str) -> str:
    return f"{ROOT}/scaled/{world.replace(' ', '-')}-{tag}.npz"


def check_seeds(seeds) -> None:
    clash = sorted(set(seeds) & set(TUNING_SEEDS))
    if clash:
        raise InputError(f"seeds {clash[:5]} are the searcher's tuning seeds (0-19); the "
                          f"any-field study starts at seed {FIRST_SEED}")


def _cells(scale, seeds, field, algorithms, **more) -> list[Cell]:
    cfg = config(scale, algorithms=algorithms, field=field, eval_trials=TRIALS,
                 online_episodes=1, **more)
    return [Cell("run", cfg, s, {}) for s in seeds]


def searchers(scale, seeds):
    """The default (scale-free) searcher and gradient ascent in every world."""
    return {w: _cells(scale, seeds, d["field"], [INFOTAXIS, GRADIENT])
            for w, d in WORLDS.items()}


def scaled(scale, seeds):
    """The same in every world's copies x 1000 and x 0.001."""
    return {scaled_name(w, t): _cells(scale, seeds, scaled_path(w, t), [INFOTAXIS, GRADIENT])
            for t in SCALES for w in WORLDS}


def oracle(scale, seeds):
    """The searcher given the hypothesis fitted to the whole field (an oracle)."""
    return {w: _cells(scale, seeds, d["field"], [INFOTAXIS], infotaxis=ORACLE)
            for w, d in WORLDS.items()}


def today(scale, seeds):
    """The searcher before issue 34 (release and threshold relative to the field's max)."""
    return {w: _cells(scale, seeds, d["field"], [INFOTAXIS], infotaxis=TODAY)
            for w, d in WORLDS.items()}


EXPERIMENTS = {
    "searchers": ("the scale-free searcher and gradient ascent in every world", searchers),
    "scaled": ("the same with every concentration x 1000 and x 0.001", scaled),
    "oracle": ("the searcher given the model fitted to the whole field (oracle)", oracle),
    "today": ("the searcher before issue 34 (amplitude = prior)", today),
}
