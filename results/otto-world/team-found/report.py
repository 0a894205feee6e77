"""PLAN.md's table and its two tests (H1: BV-F's loss from p 0 to p 0.8 below space-aware
infotaxis's; H2: BV-F below BV-H at p 0.8), Holm over the two, on the finished cells; writes
report.md and results.json beside it.

    .venv/bin/python results/otto-world/team-found/report.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "team-lossy"))

from report import ci, one_sided, outcome_table  # noqa: E402  (team-lossy's report.py)

from mbmarl.reporting.stats import holm  # noqa: E402

SEED = 711
BV_F = "belief-value, space-aware before a hit and once found"
BV_H = "belief-value, space-aware before a hit"
SA = "space-aware infotaxis"


def main() -> None:
    cells, missing, lines, table = outcome_table(
        (BV_F, BV_H, SA), HERE, "Four agents in OTTO's world, the network kept to beliefs it met",
        SEED)
    tests = []
    if all(cells[(n, p)] is not None for n in (BV_F, SA) for p in (0.0, 0.8)):
        lf = cells[(BV_F, 0.8)]["steps"] - cells[(BV_F, 0.0)]["steps"]
        ls = cells[(SA, 0.8)]["steps"] - cells[(SA, 0.0)]["steps"]
        tests.append(("H1", f"{BV_F}: loss p 0 -> 0.8 below {SA}'s", lf, ls))
    if cells[(BV_F, 0.8)] is not None and cells[(BV_H, 0.8)] is not None:
        tests.append(("H2", f"{BV_F} below {BV_H} at p 0.8", cells[(BV_F, 0.8)]["steps"],
                      cells[(BV_H, 0.8)]["steps"]))
    rows = []
    for name, what, a, b in tests:
        d = a - b
        t, w = one_sided(d)
        rows.append({"hypothesis": name, "what": what, "judged": float(a.mean()),
                     "against": float(b.mean()), "difference": ci(d)[0],
                     "difference_ci95": ci(d)[1], "p": t, "wilcoxon_p": w})
    for row, adj in zip(rows, holm([r["p"] for r in rows]), strict=True):
        row["holm_p"] = adj
        row["verdict"] = "shown" if adj is not None and adj < 0.05 else "not shown"
    if rows:
        lines += ["", "The plan's tests (per-agent steps, failures at the limit, per world; "
                  "one-sided paired t over the worlds, Holm over the two):", "",
                  "| | hypothesis | judged | against | difference ± 95 % | p (t) | Wilcoxon p "
                  "| Holm p | verdict |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            lines.append(f"| {r['hypothesis']} | {r['what']} | {r['judged']:+.1f} | "
                         f"{r['against']:+.1f} | {r['difference']:+.1f} ± "
                         f"{r['difference_ci95']:.1f} | {r['p']:.2g} | {r['wilcoxon_p']:.2g} | "
                         f"{r['holm_p']:.2g} | {r['verdict']} |")
    (HERE / "report.md").write_text("\n".join(lines) + "\n")
    (HERE / "results.json").write_text(json.dumps({"cells": table, "tests": rows,
                                                   "missing": missing}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
