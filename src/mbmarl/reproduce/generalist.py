"""The generalist study (``mbmarl reproduce --study generalist``, issue 22): one searcher for
plumes it has never seen. Planned first: ``results/generalist/PLAN.md`` (hypotheses, seeds,
tests, correction), which :mod:`mbmarl.reproduce.generalist_report` rules by.

Every learner trains on the train split of one field family (``results/generalist/family``,
made by ``results/generalist/make_fields.sh``) or, for MBMARL the paper's way, on the default
field, and is then evaluated in every test world one field at a time (``transfer`` cells);
the model-based searchers, which do not learn, run in each test world on the same starts
(a run's evaluation starts depend only on the seed, the world and the trials). 4 agents,
p 0.5, greedy and with epsilon 0.05, :data:`TRIALS` trials per seed and world.
"""

from __future__ import annotations

from mbmarl.algos.registry import BELIEF_INPUT, GRADIENT, INFOTAXIS, MBMARL, RECURRENT
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config
from mbmarl.support.errors import InputError

FIRST_SEED = 400
TUNING_SEEDS = range(390, 395)  # every setting of the learners was chosen on these
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
TRIALS = 4  # per seed and world: infotaxis keeps a belief per agent
FAMILY = "results/generalist/family"
HELD_OUT = 8
WORLDS = {
    **{f"held-out {i}": {"env": "plume", "field": f"{FAMILY}/heldout/field_{i:03d}.npz"}
       for i in range(HELD_OUT)},
    **{f"cloud {i}": {"env": "plume", "field": f"results/generalist/clouds/cloud-{i}.csv"}
       for i in range(2)},
    "plume-b": {"env": "plume", "field": "results/science/fields/plume-b.npz"},
    "survey-c": {"env": "plume", "field": "results/science/fields/survey-c.csv"},
}
# the learners' settings, chosen on the tuning seeds (PLAN.md); MBMARL keeps the quick
# scale's sizes, which the budget study found it does not improve on
MEMORY_EPISODES = {"smoke": 4, "quick": 1000, "paper": 1000}


def check_seeds(seeds) -> None:
    clash = sorted(set(seeds) & set(TUNING_SEEDS))
    if clash:
        raise InputError(f"seeds {clash} were used to tune the learners (390-394); the "
                          f"generalist study starts at seed {FIRST_SEED}")


def _transfer(scale, seeds, cfg) -> list[Cell]:
    return [Cell("transfer", cfg, s, {"worlds": WORLDS, "trials": TRIALS}) for s in seeds]


def learned(scale, seeds):
    """The learners with memory and MBMARL trained on the family's train split, and MBMARL
    trained on the default field alone; each evaluated in every test world."""
    memory = config(scale, algorithms=[RECURRENT, BELIEF_INPUT], env="plume-family",
                    field=FAMILY, eval_trials=TRIALS,
                    online_episodes=MEMORY_EPISODES[scale.name])
    family = config(scale, algorithms=[MBMARL], env="plume-family", field=FAMILY,
                    eval_trials=TRIALS)
    default = config(scale, algorithms=[MBMARL], eval_trials=TRIALS)
    return {"memory @ family": _transfer(scale, seeds, memory),
            "mbmarl @ family": _transfer(scale, seeds, family),
            "mbmarl @ default field": _transfer(scale, seeds, default)}


def searchers(scale, seeds):
    """Infotaxis with the plume inferred (the default searcher) and gradient ascent in every
    test world; nothing trains, so one "online" episode."""
    out = {}
    for label, world in WORLDS.items():
        cfg = config(scale, algorithms=[INFOTAXIS, GRADIENT], field=world["field"],
                     eval_trials=TRIALS, online_episodes=1,
                     infotaxis={"amplitude": "prior"})  # the searcher it ran (before issue 34)
        out[f"searchers @ {label}"] = [Cell("run", cfg, s, {}) for s in seeds]
    return out


EXPERIMENTS = {
    "learned": ("the learners trained on the family (and MBMARL on the default field), "
                "evaluated in every test world", learned),
    "searchers": ("inferred-plume infotaxis and gradient ascent in every test world",
                  searchers),
}
