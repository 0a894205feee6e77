"""The before-detection study's report, ruled by ``results/before-detection/PLAN.md``: per
controller and world the protocol's numbers (per seed the mean over the world's trials; then
mean, 95 % CI and n over seeds; greedy and with epsilon), the issue's targets on family P, and
the planned families (paired t over seeds, Wilcoxon beside it, Holm within each family):

- P: idle-cast against the default searcher over the new family's held-out fields pooled
  (per-agent success, greedy and epsilon; team steps), and its team steps against gradient
  ascent with epsilon's;
- N: idle-cast's per-agent success not lower than the default's by more than 0.05 (one-sided),
  on the default field, plume-b and survey-c, each on its own.

The generalist study's held-out fields are shown, never tested (1-4 and 7 were tuning fields of
the choice, marked "tuned on"). Time to the source is the team's: the steps until the first
agent found it, a failure counted at the step limit.
"""

from __future__ import annotations

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.artifacts.folders import write_json
from mbmarl.reporting import stats
from mbmarl.reproduce.any_field_report import per_seed
from mbmarl.reproduce.before_detection import NO_HARM, PRIMARY, TUNED_ON, WORLDS
from mbmarl.reproduce.report_kit import (
    GRADIENT_ASCENT,
    PROTOCOL_METRICS,
    PROTOCOLS,
    STEPS_VS_GRADIENT_EPS,
    comparison_cells,
    pair_by_seed,
    seed_stat,
    target_lines,
    target_rows,
    world_lines,
    write_report_md,
)

IDLE, DEFAULT = f"idle-cast {INFOTAXIS}", f"default {INFOTAXIS}"
CONTROLLERS = (IDLE, DEFAULT, GRADIENT_ASCENT)
STEPS, SUCCESS = "first_censored_steps", "agent_success_rate"
MARGIN, TARGET_AGENT, TARGET_ANY = 0.05, 0.95, 0.99
NAMES = {("searchers", INFOTAXIS): IDLE, ("searchers", GRADIENT): GRADIENT_ASCENT,
         ("default", INFOTAXIS): DEFAULT}


def rows(experiments: dict, results: dict) -> dict:
    """``{controller: {world: {seed: result row}}}`` from the finished cells."""
    out: dict = {c: {} for c in CONTROLLERS}
    for exp, conditions in experiments.items():
        for world, cells in conditions.items():
            for cell in cells:
                for algo, row in results.get(cell.key, {}).get("algorithms", {}).items():
                    name = NAMES.get((exp, algo))
                    if name is not None:
                        out[name].setdefault(world, {})[cell.seed] = row
    return out


def world_table(table: dict) -> dict:
    """``{controller: {world: {protocol: {metric: seed stat}}}}``."""
    return {c: {w: {p: {m: seed_stat(list(per_seed(table, c, [w], m, e).values()))
                        for m, _ in PROTOCOL_METRICS} for p, e in PROTOCOLS}
                for w in WORLDS if w in table[c]} for c in CONTROLLERS}


def _non_inferior(a: dict, b: dict, what: str) -> dict:
    seeds = sorted(set(a) & set(b))
    return {**stats.non_inferior([a[k] for k in seeds], [b[k] for k in seeds], MARGIN, what),
            "seeds": seeds}


def hypotheses(table: dict) -> list[dict]:
    primary = list(PRIMARY)
    fam_p = []
    for proto, e in PROTOCOLS:
        fam_p.append({"family": "P", "id": "success-vs-default", "protocol": proto,
                      **pair_by_seed(per_seed(table, IDLE, primary, SUCCESS, e),
                                     per_seed(table, DEFAULT, primary, SUCCESS, e),
                                     f"per-agent success, idle-cast vs default ({proto}), new "
                                     "held-out family")})
    fam_p.append({"family": "P", "id": "steps-vs-default", "protocol": "greedy",
                  **pair_by_seed(per_seed(table, DEFAULT, primary, STEPS, False),
                                 per_seed(table, IDLE, primary, STEPS, False),
                                 "team steps, default vs idle-cast (greedy), new held-out "
                                 "family (H: idle-cast's lower)")})
    fam_p.append({"family": "P", "id": STEPS_VS_GRADIENT_EPS, "protocol": "greedy",
                  **pair_by_seed(per_seed(table, GRADIENT_ASCENT, primary, STEPS, True),
                                 per_seed(table, IDLE, primary, STEPS, False),
                                 f"team steps, {GRADIENT_ASCENT} with epsilon vs idle-cast "
                                 "(greedy), new held-out family (H: idle-cast's lower)")})
    fam_n = [{"family": "N", "id": f"not-worse-{w}", "protocol": "greedy",
              **_non_inferior(per_seed(table, IDLE, [w], SUCCESS, False),
                              per_seed(table, DEFAULT, [w], SUCCESS, False),
                              f"per-agent success, idle-cast vs default (greedy), {w} (H: not "
                              f"{MARGIN} lower)")} for w in NO_HARM]
    ruled = stats.rule_family(fam_p)
    for r, q in zip(fam_n, stats.holm([r.get("p") for r in fam_n]), strict=True):
        shown = q is not None and q < stats.ALPHA
        ruled.append({**r, "p_holm": q, "verdict": "not worse by 0.05 (shown)" if shown
                      else ("no conclusion" if q is None else "not shown")})
    return ruled


def targets(worlds: dict) -> list[dict]:
    """Family P's worlds one by one, greedy and epsilon: idle-cast's per-agent success >= 0.95
    and any-agent >= 0.99 (means over seeds)."""
    return target_rows(worlds[IDLE], list(PRIMARY), TARGET_AGENT, TARGET_ANY)


def _world_label(w: str) -> str:
    tuned = w.startswith("held-out ") and int(w.rsplit(" ", 1)[1]) in TUNED_ON
    return f"{w} (tuned on)" if tuned else w


def write_report(experiments, results, scale, out, missing=None) -> dict:
    table = rows(experiments, results)
    worlds = world_table(table)
    hyp = hypotheses(table)
    tgt = targets(worlds)
    doc = {"study": "before-detection", "scale": scale.name, "worlds": worlds,
           "hypotheses": hyp, "targets": tgt, "missing": missing or []}
    write_json(out / "results.json", doc, indent=1)
    head = __doc__.split("\n\n", 1)[1].strip()
    lines = ["# The before-detection study (issue 34)", ""]
    if missing:
        lines += [f"**Partial report**: {len(missing)} cells of the plan are missing (not run "
                  "yet or damaged); every verdict below is partial.", ""]
    lines += [head, "", "## Planned comparisons", "",
              "| family | comparison | A | B | A wins / losses | p | Wilcoxon p | Holm p | "
              "verdict |", "| --- " * 9 + "|"]
    for h in hyp:
        lines.append(f"| {h['family']} | {h['comparison']} | {comparison_cells(h)} | "
                     f"**{h['verdict']}** |")
    lines += ["", "## Targets on the new family, world by world (idle-cast; means over seeds)",
              "", "| world | protocol | per agent | any agent | >= 0.95 and >= 0.99 |",
              "| --- | --- | --- | --- | --- |"]
    lines += target_lines(tgt)
    lines += ["", "## Every controller in every world (mean ± 95 % CI over seeds, n)", ""]
    lines += world_lines(worlds, CONTROLLERS, _world_label)
    write_report_md(out, lines)
    return {"out": str(out), "cells": len(results),
            "verdicts": [{"family": h["family"], "id": h["id"], "protocol": h["protocol"],
                          "verdict": h["verdict"]} for h in hyp]}
