"""The strong-behaviors study's report, ruled by ``results/strong-behaviors/PLAN.md``: per stage,
every controller's protocol numbers per world (per seed the mean over its trials; then mean,
95 % CI and n over seeds; greedy and with epsilon), f(t) per world, and the planned families,
each a paired t-test over the seeds (Wilcoxon's p beside it, not used), Holm-corrected on its
own per stage:

- N (non-inferiority of success): per-agent success of MBMARL-X is not lower than the best
  single candidate's by more than 0.05 (one-sided, H0: MBMARL-X - best <= -0.05); the best
  single candidate of a world is the one of gradient ascent and infotaxis with the higher mean
  on the same seeds;
- T (team steps): MBMARL-X against gradient ascent and against infotaxis (two-sided);
- R (selection against random switching): MBMARL-X against RS-X on per-agent success and on
  team steps (two-sided);

for X in S (candidates gradient ascent and infotaxis) and SB (the BCQ behaviors beside them),
on every world of the stage. A verdict needs a Holm-adjusted p below 0.05; otherwise "no
difference shown". Greedy is primary; the same families with epsilon 0.05 are exploratory. The
paper's MBMARL and random switching over its own candidates are shown beside, untested.

Team steps are the team's: the steps until the first agent found the source, a failed trial
counted at the step limit (a lower bound on a failed trial's time).
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MBMARL, RANDOM_SWITCH
from mbmarl.reporting import stats
from mbmarl.reproduce import strong_behaviors as sb
from mbmarl.reproduce.report_kit import (
    PROTOCOL_METRICS,
    PROTOCOLS,
    fmt_ci,
    fmt_p,
    protocol_row,
    seed_stat,
    step_limit,
    survival_lines,
    survival_stats,
    with_censored,
    write_report_md,
)
from mbmarl.settings.defaults import MAX_STEPS

MARGIN = 0.05  # N's non-inferiority margin on per-agent success
SUCCESS, STEPS = "agent_success_rate", "first_censored_steps"
NO_DIFFERENCE = "no difference shown"
NOT_TESTED = "not tested (fewer than 2 paired seeds)"

MB_S, RS_S, MB_SB, RS_SB = "MBMARL-S", "RS-S", "MBMARL-SB", "RS-SB"
GA, IT = "gradient ascent", INFOTAXIS
MB_P, RS_P = "MBMARL (paper)", "RS (paper)"
CONTROLLERS = (MB_S, RS_S, GA, IT, MB_SB, RS_SB, MB_P, RS_P)
LABELS = {(sb.STRONG, MBMARL): MB_S, (sb.STRONG, RANDOM_SWITCH): RS_S,
          (sb.STRONG, GRADIENT): GA, (sb.STRONG, INFOTAXIS): IT,
          (sb.STRONG_BCQ, MBMARL): MB_SB, (sb.STRONG_BCQ, RANDOM_SWITCH): RS_SB,
          (sb.PAPER, MBMARL): MB_P, (sb.PAPER, RANDOM_SWITCH): RS_P}
CANDIDATES = (GA, IT)
# arm X -> (MBMARL-X, RS-X)
ARMS = {"S": (MB_S, RS_S), "SB": (MB_SB, RS_SB)}
FAMILIES = ("N", "T", "R")


def rows(experiments: dict, results: dict) -> dict:
    """``{stage: {controller: {world: {seed: protocol row}}}}`` from the finished cells (team
    steps derived from a row's counts where it lacks them)."""
    out: dict = {}
    for exp, conditions in experiments.items():
        if exp not in sb.STAGES:
            continue
        table = out.setdefault(exp, {c: {} for c in CONTROLLERS})
        for cond, cells in conditions.items():
            arm, world = sb.parse_condition(cond)
            limit = int(cells[0].config.get("max_steps", MAX_STEPS))
            for cell in cells:
                if cell.key not in results:
                    continue
                for algo, row in results[cell.key]["algorithms"].items():
                    name = LABELS.get((arm, algo))
                    if name is None:
                        continue
                    g = with_censored(row, limit)
                    if g.get("explore"):
                        g = {**g, "explore": with_censored(g["explore"], limit)}
                    table[name].setdefault(world, {})[cell.seed] = g
    return out


def per_seed(table: dict, controller: str, world: str, metric: str, explore: bool) -> dict:
    """``{seed: the metric}`` of a controller in a world (seeds that have it)."""
    out = {}
    for s, row in sorted(table.get(controller, {}).get(world, {}).items()):
        v = protocol_row(row, explore).get(metric)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            out[s] = float(v)
    return out


def _paired(test, a: dict, b: dict, *args) -> dict:
    """``test`` over the seeds both ``{seed: value}`` sides have, with the mean, 95 % CI and n
    of A, B and A - B over those seeds."""
    seeds = sorted(set(a) & set(b))
    x, y = np.array([a[s] for s in seeds], float), np.array([b[s] for s in seeds], float)
    return {**test(x, y, *args), "seeds": seeds, "a": seed_stat(list(x)),
            "b": seed_stat(list(y)), "difference": seed_stat(list(x - y))}


def two_sided(a: dict, b: dict, what: str) -> dict:
    """The paired t-test (two-sided) of A against B over the seeds both have."""
    return _paired(stats.paired, a, b, what)


def non_inferior(a: dict, b: dict, margin: float, what: str) -> dict:
    """The one-sided paired test of H0: A - B <= -margin over the seeds both have."""
    return _paired(stats.non_inferior, a, b, margin, what)


def best_candidate(table: dict, world: str, explore: bool, seeds=None) -> dict:
    """The single candidate (gradient ascent or infotaxis) with the higher mean per-agent
    success in ``world`` on the seeds both (and ``seeds``, where given) have; gradient ascent
    on a tie. ``{"name", "means"}``; ``name`` None where either has no seed."""
    got = {c: per_seed(table, c, world, SUCCESS, explore) for c in CANDIDATES}
    common = set(got[GA]) & set(got[IT])
    if seeds is not None:
        common &= set(seeds)
    if not common:
        return {"name": None, "means": {c: None for c in CANDIDATES}}
    means = {c: float(np.mean([got[c][s] for s in common])) for c in CANDIDATES}
    return {"name": max(CANDIDATES, key=lambda c: means[c]), "means": means,
            "seeds": sorted(common)}


def _verdict(family: str, h: dict, mb: str, other: str) -> str:
    if h["p"] is None or h["p_holm"] is None:
        return NOT_TESTED
    if not h["p_holm"] < stats.ALPHA:
        return NO_DIFFERENCE + (" (non-inferiority not shown)" if family == "N" else "")
    if family == "N":
        return f"{mb} non-inferior to {other} (margin {MARGIN})"
    up = h["a_mean"] > h["b_mean"]
    if h["outcome"] == "steps":
        return f"{mb} fewer steps than {other}" if not up else f"{mb} more steps than {other}"
    return f"{mb} higher success than {other}" if up else f"{other} higher success than {mb}"


def hypotheses(table: dict, worlds, family_name: str, partial: bool = False) -> list[dict]:
    """The stage's families N, T, R under each protocol (greedy: planned; epsilon:
    exploratory), each Holm-corrected on its own."""
    out = []
    for proto, e in PROTOCOLS:
        fam_rows: dict = {f: [] for f in FAMILIES}
        for w in worlds:
            for arm, (mb, rs) in ARMS.items():
                a_succ = per_seed(table, mb, w, SUCCESS, e)
                a_steps = per_seed(table, mb, w, STEPS, e)
                best = best_candidate(table, w, e, seeds=a_succ)
                b = best["name"]
                b_succ = ({s: v for s, v in per_seed(table, b, w, SUCCESS, e).items()
                           if s in best["seeds"]} if b else {})  # the seeds it was chosen on
                fam_rows["N"].append({
                    "world": w, "arm": arm, "a_name": mb, "b_name": b or "best candidate",
                    "outcome": "success", "best": best,
                    **non_inferior(a_succ, b_succ, MARGIN,
                                   f"{mb} vs the best single candidate ({b or '-'}), per-agent "
                                   f"success (H: not {MARGIN} lower)")})
                for c in CANDIDATES:
                    fam_rows["T"].append({
                        "world": w, "arm": arm, "a_name": mb, "b_name": c, "outcome": "steps",
                        **two_sided(a_steps, per_seed(table, c, w, STEPS, e),
                                    f"{mb} vs {c}, team steps")})
                fam_rows["R"].append({
                    "world": w, "arm": arm, "a_name": mb, "b_name": rs, "outcome": "success",
                    **two_sided(a_succ, per_seed(table, rs, w, SUCCESS, e),
                                f"{mb} vs {rs}, per-agent success")})
                fam_rows["R"].append({
                    "world": w, "arm": arm, "a_name": mb, "b_name": rs, "outcome": "steps",
                    **two_sided(a_steps, per_seed(table, rs, w, STEPS, e),
                                f"{mb} vs {rs}, team steps")})
        for f, rs_ in fam_rows.items():
            adjusted = stats.holm([r["p"] for r in rs_])
            for r, q in zip(rs_, adjusted, strict=True):
                r = {**r, "family": f"{f}-{family_name}", "protocol": proto, "p_holm": q,
                     "planned": proto == "greedy"}
                v = _verdict(f, r, r["a_name"], r["b_name"])
                if v != NOT_TESTED and not r["planned"]:
                    v += " (exploratory)"
                if partial:
                    v += " (partial)"
                out.append({**r, "verdict": v})
    return out


def steps_target(hyp: list[dict], worlds) -> dict:
    """The issue's target, read from family T (greedy): MBMARL-X's team steps shown below
    every candidate alone (Holm p < 0.05, both comparisons) on at least half the worlds."""
    out = {}
    for arm, (mb, _) in ARMS.items():
        below = []
        for w in worlds:
            t = [h for h in hyp if h["family"].startswith("T-") and h["protocol"] == "greedy"
                 and h["arm"] == arm and h["world"] == w]
            if len(t) == len(CANDIDATES) and all(
                    h["p_holm"] is not None and h["p_holm"] < stats.ALPHA
                    and h["a_mean"] < h["b_mean"] for h in t):
                below.append(w)
        out[arm] = {"controller": mb, "worlds_below_every_candidate": below,
                    "worlds": len(worlds), "met": 2 * len(below) >= len(worlds)}
    return out


def world_table(table: dict, worlds) -> dict:
    """``{controller: {world: {protocol: {metric: seed stat}}}}`` (the paper rows too)."""
    return {c: {w: {p: {m: seed_stat(list(per_seed(table, c, w, m, e).values()))
                        for m, _ in PROTOCOL_METRICS} for p, e in PROTOCOLS}
                for w in worlds if table.get(c, {}).get(w)} for c in CONTROLLERS}


def survival_table(table: dict, worlds) -> dict:
    """``{world: {controller: f(t) mean and CI over seeds}}`` (greedy), where every seed has
    it."""
    out = {}
    for w in worlds:
        for c in CONTROLLERS:
            got = list(table.get(c, {}).get(w, {}).values())
            f = survival_stats(got) if got else None
            if f:
                out.setdefault(w, {})[c] = f
    return out


def planned_seeds(scale) -> list[int]:
    return list(range(sb.FIRST_SEED, sb.FIRST_SEED + sb.SEEDS[scale.name]))


def stage_progress(stage: str, scale, results: dict) -> dict:
    """How many of the stage's planned cells (at the scale's planned seeds) have a result."""
    cells = [c for cs in sb.EXPERIMENTS[stage][1](scale, planned_seeds(scale)).values()
             for c in cs]
    done = sum(c.key in results for c in cells)
    return {"planned": len(cells), "done": done, "complete": done == len(cells)}


def _figure(survival: dict, limit: int, out, stage: str, family: str):
    if not survival:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worlds = list(survival)
    cols = min(4, len(worlds))
    rows_ = math.ceil(len(worlds) / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(4 * cols, 3.3 * rows_), squeeze=False,
                             sharey=True)
    for ax, w in zip(axes.flat, worlds, strict=False):
        survival_lines(ax, survival[w].items(), limit, alpha=0.1)
        ax.set_title(w, fontsize=9)
        ax.set_ylim(0, 1.02)
    for ax in list(axes.flat)[len(worlds):]:
        ax.set_visible(False)
    axes[0][0].set_ylabel("f(t): agents not at the source")
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"{stage} (family {family}), greedy: mean ± 95 % CI over seeds", fontsize=9)
    fig.tight_layout()
    path = out / "figures" / f"survival-{stage}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path.relative_to(out))


def _fmt_row(h: dict) -> str:
    wl = f"{h['wins']}/{h['losses']}/{h['ties']}"
    return (f"{fmt_ci(h['a'])} | {fmt_ci(h['b'])} | {fmt_ci(h['difference'])} | {wl} | "
            f"{fmt_p(h['p'])} | {fmt_p(h.get('p_wilcoxon'))} | {fmt_p(h['p_holm'])} | "
            f"**{h['verdict']}** |")


def _fmt_best(b: dict) -> str:
    if b["name"] is None:
        return "-"
    return f"{b['name']} ({GA} {b['means'][GA]:.3f}, {IT} {b['means'][IT]:.3f})"


FAMILY_ABOUT = {
    "N": f"per-agent success, MBMARL-X against the best single candidate; one-sided, H0: "
         f"MBMARL-X - best <= -{MARGIN}",
    "T": "team steps, MBMARL-X against each candidate alone; two-sided",
    "R": "MBMARL-X against random switching among its candidates (RS-X), per-agent success and "
         "team steps; two-sided",
}


def write_report(experiments, results, scale, out, missing=None) -> dict:
    from mbmarl.artifacts.folders import write_json

    limit = step_limit(experiments)
    stages = {}
    for stage, (family, worlds) in sb.STAGES.items():
        progress = stage_progress(stage, scale, results)
        if stage not in experiments:
            stages[stage] = {"family": family, "in_report": False, **progress}
            continue
        table = rows({stage: experiments[stage]}, results).get(stage, {})
        partial = not progress["complete"]
        hyp = hypotheses(table, list(worlds), family, partial)
        stages[stage] = {
            "family": family, "in_report": True, **progress,
            "controllers": world_table(table, worlds),
            "best_candidate": {w: {p: best_candidate(table, w, e) for p, e in PROTOCOLS}
                               for w in worlds},
            "hypotheses": hyp, "steps_target": steps_target(hyp, list(worlds)),
            "survival": survival_table(table, worlds),
        }
        stages[stage]["figure"] = _figure(stages[stage]["survival"], limit, out, stage, family)
    partial = bool(missing) or any(s["in_report"] and not s["complete"] for s in stages.values())
    doc = {"study": "strong-behaviors", "scale": scale.name, "plan": "PLAN.md",
           "partial": partial, "margin": MARGIN, "stages": stages, "missing_cells": missing or []}
    write_json(out / "results.json", doc, indent=1)

    lines = [f"# The strong-behaviors study (issue 35, scale `{scale.name}`)", ""]
    if partial:
        lines += [f"**Partial report**: {len(missing or [])} cells of the plan are missing (not "
                  "run yet or damaged)" + ("" if missing else "; the plan's seeds are not all "
                                           "here") + ". A stage's verdicts are final only "
                  "where the stage says it is complete; the others are marked partial.", ""]
    for stage, st in stages.items():
        state = ("complete: its verdicts are final" if st["complete"] else
                 "not in this report" if not st["in_report"] else "partial")
        lines.append(f"- {stage} (family {st['family']}): {st['done']} of {st['planned']} "
                     f"planned cells, {state}")
    lines += ["", __doc__.split("\n\n", 1)[1].strip(), "",
              "Ruled by [PLAN.md](PLAN.md), committed before any cell ran. Verdicts use the "
              "paired t-test's Holm-adjusted p within each family and stage.", ""]
    cols = [f"{p}: {n}" for p, _ in PROTOCOLS for _, n in PROTOCOL_METRICS]
    for stage, st in stages.items():
        if not st["in_report"]:
            continue
        fam = st["family"]
        lines += [f"## {stage} (family {fam})", "",
                  "### Every controller in every world (mean ± 95 % CI over seeds, n)", "",
                  "The paper rows (MBMARL and random switching over the BCQ behaviors) are "
                  "reference rows, untested.", "",
                  "| controller | world | " + " | ".join(cols) + " |",
                  "| --- | --- | " + "--- | " * len(cols)]
        for c in CONTROLLERS:
            for w, by in st["controllers"][c].items():
                lines.append(f"| {c} | {w} | " + " | ".join(
                    fmt_ci(by[p][m]) for p, _ in PROTOCOLS for m, _ in PROTOCOL_METRICS) + " |")
        lines += ["", "### The best single candidate per world (per-agent success, means on the "
                  "seeds both have)", "", "| world | greedy | epsilon |", "| --- | --- | --- |"]
        for w, by in st["best_candidate"].items():
            lines.append(f"| {w} | {_fmt_best(by['greedy'])} | {_fmt_best(by['epsilon'])} |")
        for proto, _ in PROTOCOLS:
            tag = "planned" if proto == "greedy" else "exploratory (not in the plan's families)"
            for f in FAMILIES:
                hs = [h for h in st["hypotheses"]
                      if h["family"] == f"{f}-{fam}" and h["protocol"] == proto]
                lines += ["", f"### Family {f}-{fam}, {proto} ({tag}): {FAMILY_ABOUT[f]}", "",
                          f"{len(hs)} comparisons, Holm within the family.", "",
                          "| world | arm | comparison | A | B | A - B | A wins/losses/ties | p | "
                          "Wilcoxon p | Holm p | verdict |", "| --- " * 11 + "|"]
                for h in hs:
                    lines.append(f"| {h['world']} | {h['arm']} | {h['a_name']} vs "
                                 f"{h['b_name']}, {h['outcome']} | {_fmt_row(h)}")
        lines += ["", "### The issue's target (read from family T, greedy)", "",
                  "MBMARL-X's team steps shown below every candidate alone on at least half "
                  "the worlds.", "", "| arm | worlds shown below both candidates | target met |",
                  "| --- | --- | --- |"]
        for arm, t in st["steps_target"].items():
            shown = ", ".join(t["worlds_below_every_candidate"]) or "none"
            lines.append(f"| {arm} ({t['controller']}) | {len(t['worlds_below_every_candidate'])}"
                         f" of {t['worlds']}: {shown} | {'yes' if t['met'] else 'no'}"
                         f"{' (partial)' if not st['complete'] else ''} |")
        if st["figure"]:
            lines += ["", "### f(t) per world (greedy)", "", f"![f(t)]({st['figure']})"]
        lines.append("")
    write_report_md(out, lines)
    answers = [f"{h['family']} {h['world']} {h['a_name']} vs {h['b_name']} ({h['outcome']}): "
               f"{h['verdict']} (Holm p {fmt_p(h['p_holm'])})"
               for st in stages.values() if st["in_report"]
               for h in st["hypotheses"] if h["planned"]]
    return {"out": str(out), "cells": len(results), "partial": partial, "answers": answers}
