"""The paper-budget study (``mbmarl reproduce --study paper-budget --scale paper``, issue 35):
the paper's whole pipeline at its whole budget, never run before: 2000 collection episodes,
offline training until the pool is full, 2000 online episodes, with MAAC and REINFORCE trained
for as long. Planned first: ``results/paper-budget/PLAN.md``, which rules C2, C4, C5 and C8
with the paper report's own claims (:func:`mbmarl.reproduce.paper_report.claims`, one Holm family).

Every cell of a seed and an agent count holds every controller, so the collection DQN, MBMARL,
plain BCQ, MAAC, REINFORCE, gradient ascent and random switching share the seed's data set and
evaluation starts: every comparison is paired over seeds. The experiment ids are the paper's
(fig4b, fig5, table_ga) so that the paper's report reads them; fig4b and table_ga are fig5's
4-agent cells (3 behaviors: the paper's table uses 4, stated in the plan), so ``--only fig4b``
runs the cells that settle C2 and C8 first.
"""

from __future__ import annotations

from mbmarl.algos.registry import GRADIENT, RANDOM_SWITCH
from mbmarl.reproduce import paper_report
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import ALL4, config
from mbmarl.support.errors import InputError

FIRST_SEED = 600
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}
# earlier studies' seeds (0-509) and the ones other plans hold (610-619, 700-709)
TAKEN = (range(0, 510), range(610, 620), range(700, 710), range(800, 810))
CONTROLLERS = [*ALL4, GRADIENT, RANDOM_SWITCH]
AGENTS = (2, 4, 6)


def check_seeds(seeds) -> None:
    clash = sorted(s for s in seeds if any(s in r for r in TAKEN))
    if clash:
        raise InputError(f"seeds {clash[:5]}{'...' if len(clash) > 5 else ''} belong to "
                          f"other studies (0-509, 610-619, 700-709, 800-809); the paper-budget "
                          f"study starts at seed {FIRST_SEED}")


def _cells(scale, seeds, agents) -> list[Cell]:
    cfg = config(scale, agents=agents, algorithms=CONTROLLERS)
    return [Cell("run", cfg, s, {}) for s in seeds]


def fig5(scale, seeds):
    return {f"n={n}": _cells(scale, seeds, n) for n in AGENTS}


def four(scale, seeds):
    return {"n=4": _cells(scale, seeds, 4)}


EXPERIMENTS = {
    "fig4b": ("collection DQN vs MBMARL at the whole budget (the 4-agent cells)", four),
    "fig5": ("MBMARL, BCQ, MAAC, REINFORCE, gradient ascent, random switching for 2, 4, 6 "
             "agents at the whole budget", fig5),
    "table_ga": ("MBMARL vs gradient ascent at the whole budget (the 4-agent cells)", four),
}


def write_report(experiments, results, scale, out, missing=None) -> dict:
    """The paper's report on the finished cells; a partial one says so at its top."""
    note = (f"**Partial report**: {len(missing)} cells of the plan are missing (not run yet "
            "or damaged); every verdict below is partial.") if missing else None
    return paper_report.write_report(experiments, results, scale, out, note=note)
