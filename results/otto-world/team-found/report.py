"""PLAN.md's table and its two tests (H1: BV-F's loss from p 0 to p 0.8 below space-aware
infotaxis's; H2: BV-F below BV-H at p 0.8), Holm over the two, on the finished cells; writes
report.md and results.json beside it.

    .venv/bin/python results/otto-world/team-found/report.py
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "team-lossy"))

from report import judge, outcome_table, paired_row, stats_cells, write  # noqa: E402
from run import BV_F, BV_H, SA, STUDIES  # noqa: E402  (team-lossy's)

SEED, SEARCHERS = STUDIES["team-found"]


def main() -> None:
    cells, missing, lines, table = outcome_table(
        SEARCHERS, HERE, "Four agents in OTTO's world, the network kept to beliefs it met", SEED)
    tests = []
    if all(cells[(n, p)] is not None for n in (BV_F, SA) for p in (0.0, 0.8)):
        lf = cells[(BV_F, 0.8)]["steps"] - cells[(BV_F, 0.0)]["steps"]
        ls = cells[(SA, 0.8)]["steps"] - cells[(SA, 0.0)]["steps"]
        tests.append(("H1", f"{BV_F}: loss p 0 -> 0.8 below {SA}'s", lf, ls))
    if cells[(BV_F, 0.8)] is not None and cells[(BV_H, 0.8)] is not None:
        tests.append(("H2", f"{BV_F} below {BV_H} at p 0.8", cells[(BV_F, 0.8)]["steps"],
                      cells[(BV_H, 0.8)]["steps"]))
    rows = [paired_row({"hypothesis": name, "what": what, "judged": float(a.mean()),
                        "against": float(b.mean())}, a - b) for name, what, a, b in tests]
    judge(rows)
    if rows:
        lines += ["", "The plan's tests (per-agent steps, failures at the limit, per world; "
                  "one-sided paired t over the worlds, Holm over the two):", "",
                  "| | hypothesis | judged | against | difference ± 95 % | p (t) | Wilcoxon p "
                  "| Holm p | verdict |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            lines.append(f"| {r['hypothesis']} | {r['what']} | {r['judged']:+.1f} | "
                         f"{r['against']:+.1f} | {stats_cells(r)}")
    write(HERE, lines, table, rows, missing)


if __name__ == "__main__":
    main()
