"""The any-field study's report, ruled by ``results/any-field/PLAN.md``: per controller and
world the protocol's numbers (per seed the mean over the world's trials; then mean, 95 % CI and
n over seeds; greedy and with epsilon), the issue's targets world by world, and the planned
families (paired t over seeds, Wilcoxon beside it, Holm within each family):

- A: the scale-free searcher against gradient ascent over the held-out worlds (team steps,
  failures at the limit, against gradient ascent with epsilon; per-agent success);
- B: the scale-free searcher against the searcher before issue 34 over the held-out worlds;
- C: the scale-free searcher's per-agent success with every reading x 1000 and x 0.001 against
  x 1, over every world;
- D: the scale-free searcher against the fitted-model oracle over every world.

Time to the source is the team's: the steps until the first agent found it, a failure counted
at the step limit.
"""

from __future__ import annotations

import numpy as np

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.artifacts.folders import write_json
from mbmarl.reporting import stats
from mbmarl.reproduce.any_field import HELD_OUT, SCALES, WORLDS, scaled_name
from mbmarl.reproduce.report_kit import (
    GRADIENT_ASCENT,
    PROTOCOL_METRICS,
    PROTOCOLS,
    STEPS_VS_GRADIENT_EPS,
    comparison_cells,
    pair_by_seed,
    protocol_row,
    seed_stat,
    target_lines,
    target_rows,
    world_lines,
    write_report_md,
)

SEARCHER = f"scale-free {INFOTAXIS}"
TODAY, ORACLE = f"{INFOTAXIS} before issue 34", "fitted-model oracle"
CONTROLLERS = (SEARCHER, GRADIENT_ASCENT, TODAY, ORACLE)
STEPS, SUCCESS = "first_censored_steps", "agent_success_rate"
TARGET_AGENT, TARGET_ANY = 0.95, 0.99


def _name(experiment: str, algo: str) -> str | None:
    if algo == GRADIENT:
        return GRADIENT_ASCENT if experiment in ("searchers", "scaled") else None
    return {"searchers": SEARCHER, "scaled": SEARCHER, "today": TODAY,
            "oracle": ORACLE}.get(experiment) if algo == INFOTAXIS else None


def rows(experiments: dict, results: dict) -> dict:
    """``{controller: {world: {seed: result row}}}`` from the finished cells (a scaled copy is
    its own world, named ``"<world> x1000"``)."""
    out: dict = {c: {} for c in CONTROLLERS}
    for exp, conditions in experiments.items():
        for world, cells in conditions.items():
            for cell in cells:
                if cell.key not in results:
                    continue
                for algo, row in results[cell.key]["algorithms"].items():
                    name = _name(exp, algo)
                    if name is not None:
                        out[name].setdefault(world, {})[cell.seed] = row
    return out


def per_seed(table: dict, controller: str, worlds, metric: str, explore: bool) -> dict:
    """``{seed: the metric averaged over ``worlds``}``, seeds that have every one of them."""
    by = table.get(controller, {})
    if not worlds or any(w not in by for w in worlds):
        return {}
    seeds = set.intersection(*(set(by[w]) for w in worlds))
    out = {}
    for s in sorted(seeds):
        got = [protocol_row(by[w][s], explore).get(metric) for w in worlds]
        if None not in got:
            out[s] = float(np.mean(got))
    return out


def world_table(table: dict) -> dict:
    """``{controller: {world: {protocol: {metric: seed stat}}}}``."""
    return {c: {w: {p: {m: seed_stat(list(per_seed(table, c, [w], m, e).values()))
                        for m, _ in PROTOCOL_METRICS} for p, e in PROTOCOLS}
                for w in sorted(table[c])} for c in CONTROLLERS}


def hypotheses(table: dict) -> list[dict]:
    every = list(WORLDS)
    out = []

    def add(fam, rid, proto, a, b, what):
        out.append({"family": fam, "id": rid, "protocol": proto, **pair_by_seed(a, b, what)})

    gr_eps_steps = per_seed(table, GRADIENT_ASCENT, HELD_OUT, STEPS, True)
    for proto, e in PROTOCOLS:
        add("A", STEPS_VS_GRADIENT_EPS, proto, gr_eps_steps,
            per_seed(table, SEARCHER, HELD_OUT, STEPS, e),
            f"{GRADIENT_ASCENT} with epsilon's team steps vs the searcher's ({proto}), held-out "
            "(H: the searcher's lower)")
        add("A", f"success-vs-{GRADIENT}", proto, per_seed(table, SEARCHER, HELD_OUT, SUCCESS, e),
            per_seed(table, GRADIENT_ASCENT, HELD_OUT, SUCCESS, e),
            f"per-agent success, searcher vs {GRADIENT_ASCENT} ({proto}), held-out")
    for proto, e in PROTOCOLS:
        add("B", "success-vs-today", proto, per_seed(table, SEARCHER, HELD_OUT, SUCCESS, e),
            per_seed(table, TODAY, HELD_OUT, SUCCESS, e),
            f"per-agent success, scale-free vs before issue 34 ({proto}), held-out")
        add("B", "steps-vs-today", proto, per_seed(table, TODAY, HELD_OUT, STEPS, e),
            per_seed(table, SEARCHER, HELD_OUT, STEPS, e),
            f"team steps, before issue 34 vs scale-free ({proto}), held-out (H: scale-free "
            "lower)")
    for tag in SCALES:
        for proto, e in PROTOCOLS:
            add("C", f"scale-{tag}", proto,
                per_seed(table, SEARCHER, [scaled_name(w, tag) for w in every], SUCCESS, e),
                per_seed(table, SEARCHER, every, SUCCESS, e),
                f"per-agent success, readings {tag} vs as given ({proto}), every world "
                "(H0 hoped for: no difference)")
    for proto, e in PROTOCOLS:
        add("D", "success-vs-oracle", proto, per_seed(table, SEARCHER, every, SUCCESS, e),
            per_seed(table, ORACLE, every, SUCCESS, e),
            f"per-agent success, searcher vs the fitted-model oracle ({proto}), every world")
    ruled = []
    for fam in "ABCD":
        ruled += stats.rule_family([r for r in out if r["family"] == fam])
    return ruled


def targets(worlds: dict) -> list[dict]:
    """Per world (the scaled copies too), greedy and epsilon: the searcher's per-agent success
    >= 0.95 and any-agent >= 0.99 (means over seeds)."""
    return target_rows(worlds[SEARCHER], list(worlds[SEARCHER]), TARGET_AGENT, TARGET_ANY)


def write_report(experiments, results, scale, out, missing=None) -> dict:
    table = rows(experiments, results)
    worlds = world_table(table)
    hyp = hypotheses(table)
    tgt = targets(worlds)
    doc = {"study": "any-field", "scale": scale.name, "worlds": worlds, "hypotheses": hyp,
           "targets": tgt, "missing": missing or []}
    write_json(out / "results.json", doc, indent=1)
    head = __doc__.split("\n\n", 1)[1].strip()
    lines = ["# The any-field study (issue 34)", ""]
    if missing:
        lines += [f"**Partial report**: {len(missing)} cells of the plan are missing (not run "
                  "yet or damaged); every verdict below is partial.", ""]
    lines += [head, "", "## Planned comparisons", "",
              "| family | comparison | A | B | A wins / losses | p (paired t) | Wilcoxon p | "
              "Holm p | verdict |", "| --- " * 9 + "|"]
    for h in hyp:
        lines.append(f"| {h['family']} | {h['comparison']} | {comparison_cells(h)} | "
                     f"**{h['verdict']}** |")
    lines += ["", "## Targets, world by world (the searcher; means over seeds)", "",
              "| world | protocol | per agent | any agent | >= 0.95 and >= 0.99 |",
              "| --- | --- | --- | --- | --- |"]
    lines += target_lines(tgt)
    lines += ["", "## Every controller in every world (mean ± 95 % CI over seeds, n)", ""]
    lines += world_lines(worlds, CONTROLLERS)
    write_report_md(out, lines)
    return {"out": str(out), "cells": len(results),
            "verdicts": [{"family": h["family"], "id": h["id"], "protocol": h["protocol"],
                          "verdict": h["verdict"]} for h in hyp]}
