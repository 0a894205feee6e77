"""report.md and results.json from the cells of ``run.sh``, ruled by PLAN.md (paired t over
trials with Wilcoxon beside it, Holm within each family). Run from the repository root:

    python results/unknown-plume/report.py
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats as st

from mbmarl.reporting.stats import paired, rule_family

HERE = Path(__file__).resolve().parent
FIELDS = ["default", "plume-b", "survey-c", "plume-d", "plume-e"]
CONDITIONS = ["withheld", "given", "gradient", "plus-half", "manhattan", "plain"]
LABEL = {"withheld": "infotaxis, knobs withheld (default)", "given": "infotaxis, knobs given "
         "(oracle)", "gradient": "gradient ascent", "plus-half": "withheld, offset +1/2",
         "manhattan": "withheld, Manhattan D", "plain": "withheld, plain infotaxis"}
TARGET = {"default": 0.90, "plume-b": 0.90, "survey-c": 0.80}


def ci95(x) -> float | None:
    x = np.asarray(x, float)
    if len(x) < 2:
        return None
    return float(st.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


def load(cells: Path) -> dict:
    out = {}
    for path in sorted(cells.glob("*.json")):
        row = json.loads(path.read_text())
        out[(row["field"], row["condition"])] = row
    return out


def family(rows, pairs, name):
    found = [(f, a, b) for f, a, b in pairs if (f, a) in rows and (f, b) in rows]
    tests = [paired(rows[(f, a)]["agent_success_by_trial"],
                    rows[(f, b)]["agent_success_by_trial"], f"{f}: {a} vs {b}")
             for f, a, b in found]
    ruled = rule_family(tests)
    for r, (_, a, b) in zip(ruled, found, strict=True):
        q = r["p_holm"]
        r["verdict"] = ("no difference shown" if q is None or q >= 0.05 else
                        f"{a} higher" if r["a_mean"] > r["b_mean"] else f"{b} higher")
    return {"family": name, "complete": len(found) == len(pairs), "planned": len(pairs),
            "rows": ruled}


def fmt(v, digits=3):
    return "–" if v is None else f"{v:.{digits}g}"


def main() -> int:
    rows = load(HERE / "cells")
    if not rows:
        print("no cells yet", file=sys.stderr)
        return 1
    summary = {}
    lines = ["# Infotaxis where nobody knows the plume: what ran", "",
             "Made by `results/unknown-plume/run.sh` and this script; the plan is "
             "[PLAN.md](PLAN.md). 4 agents, p 0.5, greedy, 16 trials on the evaluation stream of "
             "seed 1, the same starts for every condition of a field. Per-agent success: mean ± "
             "95 % CI over trials.", "",
             "| field | condition | per agent | any agent | steps (failures at the limit) | "
             "seconds |", "| --- | --- | --- | --- | --- | --- |"]
    for f in FIELDS:
        for c in CONDITIONS:
            r = rows.get((f, c))
            if r is None:
                continue
            by = r["agent_success_by_trial"]
            summary.setdefault(f, {})[c] = {
                "agent_success": {"mean": r["agent_success_rate"], "ci95": ci95(by), "n": len(by),
                                  "per_trial": by},
                "any_success": r["success_rate"],
                "agent_steps_failures_at_limit": r["agent_steps_failures_at_limit"],
                "seconds": r["seconds"], "command": r["command"]}
            lines.append(f"| {f} | {LABEL[c]} | {r['agent_success_rate']:.3f} ± "
                         f"{fmt(ci95(by), 2)} | {r['success_rate']:.2f} | "
                         f"{r['agent_steps_failures_at_limit']:.0f} | {r['seconds']} |")
    fams = [
        family(rows, [(f, "withheld", "gradient") for f in FIELDS],
               "A: knobs withheld vs gradient ascent"),
        family(rows, [(f, "withheld", "given") for f in FIELDS],
               "B: knobs withheld vs given (the oracle)"),
        family(rows, [(f, c, "withheld") for f in FIELDS[:3]
                      for c in ("plus-half", "manhattan", "plain")],
               "C: each choice vs the default"),
    ]
    for fam in fams:
        lines += ["", f"## {fam['family']}" + ("" if fam["complete"] else
                                                f" (partial: {len(fam['rows'])} of "
                                                f"{fam['planned']} comparisons)"), "",
                  "| comparison | A | B | wins/losses | paired t p | Wilcoxon p | Holm p | "
                  "verdict |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in fam["rows"]:
            lines.append(f"| {r['comparison']} | {fmt(r['a_mean'])} | {fmt(r['b_mean'])} | "
                         f"{r['wins']}/{r['losses']} | {fmt(r['p'], 2)} | "
                         f"{fmt(r['p_wilcoxon'], 2)} | {fmt(r['p_holm'], 2)} | {r['verdict']} |")
    lines += ["", "## The targets", ""]
    a_rows = {r["comparison"].split(":")[0]: r for r in fams[0]["rows"]}
    for f in FIELDS:
        w = summary.get(f, {}).get("withheld")
        if w is None:
            lines.append(f"- {f}: not run yet")
            continue
        m = w["agent_success"]["mean"]
        goal = TARGET.get(f)
        part = [f"per agent {m:.3f}" + (f" (target ≥ {goal:.2f}: "
                                         f"{'met' if m >= goal else 'not met'})" if goal else "")]
        ar = a_rows.get(f)
        if ar is not None:
            above = ar["verdict"] == "withheld higher"
            part.append(f"against gradient ascent {fmt(ar['b_mean'])}, Holm p "
                        f"{fmt(ar['p_holm'], 2)} ({'above' if above else 'not shown above'})")
        g = summary[f].get("given")
        if g is not None:
            o = g["agent_success"]["mean"]
            part.append(f"oracle {o:.3f} ({'within' if m >= 0.9 * o else 'not within'} 10 %)")
        lines.append(f"- {f}: " + "; ".join(part))
    (HERE / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (HERE / "results.json").write_text(json.dumps({"fields": summary, "families": fams},
                                                  indent=1) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
