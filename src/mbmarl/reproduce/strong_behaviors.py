"""The strong-behaviors study (``mbmarl reproduce --study strong-behaviors --scale quick``,
issue 35): does the paper's selector (each agent's, trained online over the lossy link,
switching every ``switch_interval`` steps) add anything when its candidates are good ones,
gradient ascent and inferred infotaxis (``selector.behaviors``, ours:
:mod:`mbmarl.algos.candidates`)? Planned first: ``results/strong-behaviors/PLAN.md``, which
:mod:`mbmarl.reproduce.strong_behaviors_report` rules by.

Three cells per seed and world, all from the seed's streams (the same collection data,
behaviors and evaluation starts: every comparison is paired over seeds):

- ``strong``: MBMARL and random switching over ``[gradient, infotaxis]`` (MBMARL-S, RS-S), and
  each candidate alone;
- ``strong+bcq``: MBMARL and random switching over ``[behaviors, gradient, infotaxis]`` (the
  BCQ behaviors beside them: MBMARL-SB, RS-SB);
- ``paper``: MBMARL and random switching over the paper's candidates (reference rows).

4 agents, p 0.5, switch interval 10, the paper preset's selector, the quick scale's collection
(60 episodes) and offline phase (3 behaviors), :data:`ONLINE_EPISODES` online episodes,
:data:`TRIALS` evaluation trials per seed, greedy and with epsilon 0.05. Candidates act with
their sections' defaults (infotaxis: the inferred, release-marginalized model). Stage 1
(experiment ``stage1``, family S) is the default field, plume-b and survey-c; stage 2
(``stage2``, family H) the generalist study's 8 held-out fields, each its own world;
``--only stage1`` runs stage 1 alone. Seeds 610-619 (held for this plan by
:data:`mbmarl.reproduce.paper_budget.TAKEN`).
"""

from __future__ import annotations

from mbmarl.algos.candidates import BEHAVIORS
from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MBMARL, RANDOM_SWITCH
from mbmarl.reproduce import generalist
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config
from mbmarl.support.errors import InputError

FIRST_SEED = 610
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
RESERVED = range(610, 620)  # the plan's seeds, held for it by paper_budget.TAKEN
TUNING_SEEDS = range(620, 625)  # where a setting would be tuned (none is planned)
AGENTS, LOSS, INTERVAL, BEHAVIOR_COUNT = 4, 0.5, 10, 3
# the smoke scale checks the machinery (its 30-step episodes, tiny networks, greedy only)
ONLINE_EPISODES = {"smoke": 4, "quick": 100, "paper": 100}
TRIALS = {"smoke": 4, "quick": 30, "paper": 30}
EPSILON = {"smoke": 0.0, "quick": 0.05, "paper": 0.05}

CANDIDATES = (GRADIENT, INFOTAXIS)  # the strong candidates, each also run alone
STRONG, STRONG_BCQ, PAPER = "strong", "strong+bcq", "paper"
# arm -> (its algorithms, its selector.behaviors; None: the paper's default candidates)
ARMS = {
    STRONG: ((MBMARL, RANDOM_SWITCH, *CANDIDATES), list(CANDIDATES)),
    STRONG_BCQ: ((MBMARL, RANDOM_SWITCH), [BEHAVIORS, *CANDIDATES]),
    PAPER: ((MBMARL, RANDOM_SWITCH), None),
}

DEFAULT_FIELD = "default field"
STAGE1 = {DEFAULT_FIELD: {"env": "plume"},  # the built-in field: no field option
          "plume-b": generalist.WORLDS["plume-b"], "survey-c": generalist.WORLDS["survey-c"]}
STAGE2 = {f"held-out {i}": generalist.WORLDS[f"held-out {i}"]
          for i in range(generalist.HELD_OUT)}
# experiment id -> (its Holm family's name, its worlds)
STAGES = {"stage1": ("S", STAGE1), "stage2": ("H", STAGE2)}


def check_seeds(seeds) -> None:
    """Only the plan's seeds (610-619): the others belong to other studies or to tuning."""
    bad = sorted(s for s in seeds if s not in RESERVED)
    if bad:
        raise InputError(f"seeds {bad[:5]}{'...' if len(bad) > 5 else ''} are not the "
                          f"strong-behaviors plan's (610-619; other studies hold 0-509, 600-609 "
                          f"and 700-709, tuning would use 620-624): it starts at seed "
                          f"{FIRST_SEED}, at most {len(RESERVED)} seeds")


def condition(arm: str, world: str) -> str:
    return f"{arm} @ {world}"


def parse_condition(name: str) -> tuple[str, str]:
    """``(arm, world)`` of a condition's name."""
    arm, world = name.split(" @ ", 1)
    return arm, world


def cell_config(scale, arm: str, world: dict) -> dict:
    """The run options of one arm's cell in one world at a scale."""
    algorithms, picks = ARMS[arm]
    more = {"online_episodes": ONLINE_EPISODES[scale.name], "eval_trials": TRIALS[scale.name],
            "eval_epsilon": EPSILON[scale.name]}
    if world.get("field") is not None:
        more["field"] = world["field"]
    if picks is not None:
        more["selector"] = {"behaviors": list(picks)}
    return config(scale, agents=AGENTS, p=LOSS, interval=INTERVAL, behaviors=BEHAVIOR_COUNT,
                  algorithms=algorithms, env=world["env"], **more)


def stage_cells(scale, seeds, worlds: dict) -> dict:
    """``{"<arm> @ <world>": [Cell per seed]}``: the three arms in every world."""
    return {condition(arm, w): [Cell("run", cell_config(scale, arm, d), s, {}) for s in seeds]
            for w, d in worlds.items() for arm in ARMS}


def stage1(scale, seeds):
    return stage_cells(scale, seeds, STAGE1)


def stage2(scale, seeds):
    return stage_cells(scale, seeds, STAGE2)


EXPERIMENTS = {
    "stage1": ("family S: MBMARL and random switching over strong candidates, each candidate "
               "alone, and the paper's MBMARL, on the default field, plume-b and survey-c",
               stage1),
    "stage2": ("family H: the same on the generalist study's 8 held-out fields", stage2),
}
