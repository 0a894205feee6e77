"""PLAN.md's tables and tests on the finished cells (run.py's cells/*.npz): the outcomes of
every searcher at every link loss, and the four one-sided paired t-tests of the belief-value
variants' loss from p 0 to p 0.8 against the Bayesian searchers', Holm over the four. Writes
report.md and results.json beside it; a missing cell is named and its rows left out.

    .venv/bin/python results/otto-world/team-lossy/report.py
"""

from __future__ import annotations

import json
import math

import numpy as np
from run import HERE, LIMIT, LOSSES, SEARCHERS, SEED, cell_path
from scipy import stats

from mbmarl.reporting.stats import holm

BELIEF_VALUE, BAYES = SEARCHERS[:2], SEARCHERS[2:]  # the variants judged, the searchers against


def outcomes(name, p, here=HERE):
    """Per world: mean per-agent steps (failures at the limit), per-agent success, team
    steps (the first agent on the source; a failure at the limit); None if not run."""
    path = cell_path(name, p, here)
    if not path.exists():
        return None
    z = np.load(path)
    ok, steps = z["success"].astype(bool), z["steps"].astype(float)
    charged = np.where(ok, steps, float(LIMIT))
    return {"steps": charged.mean(1), "success": ok.mean(1), "team": charged.min(1)}


def ci(x) -> tuple[float, float]:
    return float(np.mean(x)), float(1.96 * np.std(x, ddof=1) / math.sqrt(len(x)))


def one_sided(d) -> tuple[float, float]:
    """``(t-test p, Wilcoxon p)`` of H: mean of ``d`` below 0."""
    t = stats.ttest_1samp(d, 0.0, alternative="less").pvalue
    return float(t), float(stats.wilcoxon(d, alternative="less").pvalue if np.any(d != 0)
                           else 1.0)


def paired_row(head: dict, d) -> dict:
    """``head`` with the one-sided test of the per-world differences ``d`` (H: below 0)."""
    t, w = one_sided(d)
    mean, half = ci(d)
    return {**head, "difference": mean, "difference_ci95": half, "p": t, "wilcoxon_p": w}


def judge(rows) -> None:
    """Holm over ``rows``' p and each one's verdict, in place."""
    for row, adj in zip(rows, holm([r["p"] for r in rows]), strict=True):
        row["holm_p"] = adj
        row["verdict"] = "shown" if adj is not None and adj < 0.05 else "not shown"


def stats_cells(r) -> str:
    """A test row's difference, p values and verdict as table cells."""
    return (f"{r['difference']:+.1f} ± {r['difference_ci95']:.1f} | {r['p']:.2g} | "
            f"{r['wilcoxon_p']:.2g} | {r['holm_p']:.2g} | {r['verdict']} |")


def write(here, lines, table, tests, missing) -> None:
    """report.md and results.json in ``here``; the report printed."""
    (here / "report.md").write_text("\n".join(lines) + "\n")
    (here / "results.json").write_text(json.dumps({"cells": table, "tests": tests,
                                                   "missing": missing}, indent=1) + "\n")
    print("\n".join(lines))


def outcome_table(searchers, here, title, seed):
    """``(cells, missing, markdown lines, table rows)`` of every searcher at every loss."""
    cells = {(n, p): outcomes(n, p, here) for n in searchers for p in LOSSES}
    missing = [cell_path(n, p, here).name for (n, p), v in cells.items() if v is None]
    lines = [f"# {title}: the result", "",
             "Made by `run.py` and `report.py` (this folder) on the plan of PLAN.md; 500 worlds "
             f"of seed {seed}, 4 agents, 1283 steps.", ""]
    if missing:
        lines += [f"**Partial**: not yet run: {', '.join(missing)}.", ""]
    lines += ["| searcher | p | per-agent steps, failures at 1283 (± 95 %) | per-agent success "
              "| team steps (± 95 %) |", "| --- | --- | --- | --- | --- |"]
    table = []
    for n in searchers:
        for p in LOSSES:
            v = cells[(n, p)]
            if v is None:
                continue
            (s, sc), (t, tc) = ci(v["steps"]), ci(v["team"])
            table.append({"searcher": n, "p": p, "steps": s, "steps_ci95": sc,
                          "success": float(v["success"].mean()), "team": t, "team_ci95": tc})
            lines.append(f"| {n} | {p:g} | {s:.1f} ± {sc:.1f} | {v['success'].mean():.3f} "
                         f"| {t:.1f} ± {tc:.1f} |")
    return cells, missing, lines, table


def main() -> None:
    cells, missing, lines, table = outcome_table(
        SEARCHERS, HERE, "Four agents over the lossy link in OTTO's world", SEED)
    tests = []
    for b in BELIEF_VALUE:
        for s in BAYES:
            need = [cells[(x, p)] for x in (b, s) for p in (LOSSES[0], LOSSES[-1])]
            if any(v is None for v in need):
                continue
            lb = need[1]["steps"] - need[0]["steps"]
            ls = need[3]["steps"] - need[2]["steps"]
            tests.append(paired_row({"judged": b, "against": s, "loss_judged": float(lb.mean()),
                                     "loss_against": float(ls.mean())}, lb - ls))
    judge(tests)
    if tests:
        lines += ["", "The plan's tests: the loss L = outcome(p 0.8) - outcome(p 0) in per-agent "
                  "steps (failures at the limit), per world; H: the belief-value variant's loss "
                  "is below the Bayesian searcher's (one-sided paired t over the worlds, Holm "
                  "over the four).", "",
                  "| belief-value variant | against | its loss | theirs | difference ± 95 % "
                  "| p (t) | Wilcoxon p | Holm p | verdict |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in tests:
            lines.append(f"| {r['judged']} | {r['against']} | {r['loss_judged']:+.1f} | "
                         f"{r['loss_against']:+.1f} | {stats_cells(r)}")
    write(HERE, lines, table, tests, missing)


if __name__ == "__main__":
    main()
