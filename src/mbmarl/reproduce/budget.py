"""The budget study (``mbmarl reproduce --study budget``): do the project's answers change once
MBMARL is trained for the paper's 2000 online episodes, and is "more data makes BCQ worse" the
data or the updates? Planned first: ``results/budget/PLAN.md`` (hypotheses, seeds, tests and
correction), which :mod:`mbmarl.reproduce.budget_report` rules by.

Arms (the paper's setting: 4 agents, p 0.5, interval 10, 3 behaviors, the default field):

- ``online``: one run per seed trains MBMARL's selector for the largest budget and evaluates it
  by the protocol at every budget (``eval_at``: checkpoints of that one run); random switching,
  the best single behavior, plain BCQ and gradient ascent, which do not train online, are
  evaluated once on the same starts;
- ``maac``: MAAC for the budgets up to 1000 episodes, evaluated at each;
- ``collection``: data from each collection budget, BCQ with the same number of updates at
  every size (``offline.epoch_batches``), MBMARL's selector at the scale's online episodes.

The seeds start at :data:`FIRST_SEED`, after every seed an earlier study used or tuned on.
"""

from __future__ import annotations

from mbmarl.algos.registry import BCQ, BEST_BEHAVIOR, GRADIENT, MAAC, MBMARL, RANDOM_SWITCH
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config
from mbmarl.support.errors import InputError

FIRST_SEED = 100
# seeds the quick reproduction (0-4) and the science study (0-19, our preset chosen on them)
# used: a study meant to settle a question may not reuse them
USED_SEEDS = range(0, 20)
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
BUDGETS = {"smoke": (2, 4), "quick": (60, 250, 500, 1000, 2000),
           "paper": (60, 250, 500, 1000, 2000)}
MAAC_MAX = 1000  # MAAC's budgets stop here (it costs several times MBMARL per episode)
COLLECTION = {"smoke": (4, 8), "quick": (60, 250, 1000, 2000), "paper": (60, 250, 1000, 2000)}
EPOCH_BATCHES = {"smoke": 20, "quick": 5000, "paper": 5000}
CONTROLLERS = [MBMARL, RANDOM_SWITCH, BEST_BEHAVIOR, BCQ, GRADIENT]


def check_budgets(budgets, chunk: int = 1) -> tuple[int, ...]:
    """An increasing list of positive episode counts, each a multiple of ``chunk``."""
    b = tuple(budgets)
    if not b:
        raise InputError("--budgets names no budget")
    if any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in b):
        raise InputError(f"--budgets {list(b)}: every budget must be a whole number >= 1")
    if any(y <= x for x, y in zip(b, b[1:], strict=False)):
        raise InputError(f"--budgets {list(b)} must be increasing")
    if any(x % chunk for x in b):
        raise InputError(f"--budgets {list(b)}: every budget must be a multiple of the "
                          f"chunk of {chunk} online episodes")
    return b


def check_seeds(seeds) -> None:
    """Refuse seeds an earlier study used or tuned on (they cannot settle anything)."""
    clash = sorted(set(seeds) & set(USED_SEEDS))
    if clash:
        raise InputError(f"seeds {clash[:5]}{'...' if len(clash) > 5 else ''} were used to "
                          f"tune or by earlier studies (0-{USED_SEEDS[-1]}); the budget study "
                          f"starts at seed {FIRST_SEED} or above")


def _chunk(scale) -> int:
    return int(scale.base.get("chunk", 10))


def budgets_of(scale, budgets=None) -> tuple[int, ...]:
    return check_budgets(budgets or BUDGETS[scale.name], _chunk(scale))


def online(scale, seeds, budgets=None):
    b = budgets_of(scale, budgets)
    cfg = config(scale, algorithms=CONTROLLERS, online_episodes=b[-1], eval_at=list(b[:-1]))
    return {f"{b[-1]} episodes": [Cell("run", cfg, s, {}) for s in seeds]}


def maac(scale, seeds, budgets=None):
    b = budgets_of(scale, budgets)
    b = tuple(x for x in b if x <= MAAC_MAX) or b[:1]
    cfg = config(scale, algorithms=[MAAC], online_episodes=b[-1], eval_at=list(b[:-1]))
    return {f"{b[-1]} episodes": [Cell("run", cfg, s, {}) for s in seeds]}


def collection(scale, seeds, budgets=None):
    batches = EPOCH_BATCHES[scale.name]
    out = {}
    for episodes in COLLECTION[scale.name]:
        cfg = config(scale, algorithms=[MBMARL, BCQ], collect={"episodes": episodes},
                     offline={"epoch_batches": batches})
        out[f"{episodes} collection episodes"] = [Cell("run", cfg, s, {}) for s in seeds]
    return out


EXPERIMENTS = {
    "online": ("MBMARL evaluated at checkpoints of one 2000-episode run, beside the "
               "controllers that do not train online", online),
    MAAC: ("MAAC evaluated at checkpoints of one run up to 1000 episodes", maac),
    "collection": ("BCQ and MBMARL from 60 to 2000 collection episodes at fixed BCQ updates",
                   collection),
}
