"""The reproduction report: per experiment the numbers (mean and 95 % CI over seeds) and
figures on the paper's axes, and a verdict on each of the paper's claims C1-C10.

Verdict rule (stated in the report): every comparison is between cells that share their seeds
(seed i's cells share its data set, behaviors and evaluation starts wherever their settings
allow), so it is a **paired t-test** over the per-seed values (the Wilcoxon signed-rank p
beside it); C3 is a trend over 3-6 behaviors (per-seed slope, one-sample t) and C1 a one-sample
t against 0.1. The comparisons of all ten claims form one family: each is ruled on its
**Holm-adjusted p** (raw p beside it). A comparison "A > B" is **reproduced** when the adjusted
p < 0.05 with A's mean above B's, **not reproduced** when A's mean is below, and
**inconclusive** otherwise (or with fewer than 2 seeds). A claim made of several comparisons is
reproduced when all are, not reproduced when any is contradicted, and inconclusive otherwise.
"Final reward" is the mean average reward per agent per step over the last 20 % of online
episodes (for the collection DQN in C2, over the last 20 % of its episodes: the same window).
Steps to the source count a trial where no agent found it at the step limit ("steps, failures
at limit"); the mean over successes alone is shown beside it. Success and steps come from each
cell's evaluation at the cell's own agent count, under the project's protocol: greedy, and
again with epsilon on actions (columns marked eps). The success claims (C8, C10) are ruled on
both; a claim holds when it holds under both.
"""

from __future__ import annotations

import numpy as np

from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, REINFORCE
from mbmarl.reporting import stats
from mbmarl.reproduce.experiments import EXPERIMENTS, LEFT_OUT
from mbmarl.reproduce.report_kit import (  # noqa: F401 (the kit, importable from here too)
    PROTOCOL_METRICS,
    PROTOCOLS,
    comparison_cells,
    explore_stats,
    fmt_ci,
    fmt_p,
    fmt_stat,
    mean_curve,
    pair_by_seed,
    plot_survival,
    protocol_row,
    seed_stat,
    step_limit,
    survival_lines,
    survival_stats,
    tables,
    with_censored,
    write_report_md,
)
from mbmarl.settings.defaults import MAX_STEPS

METRICS = ("final_avg_reward", "success_rate", "agent_success_rate", "mean_steps",
           "first_censored_steps")
EXPLORE_METRICS = ("success_rate", "agent_success_rate", "mean_steps", "first_censored_steps")
FINAL_FRACTION = 0.2


def summarize(experiments: dict, results: dict) -> dict:
    """``{exp: {cond: {"algorithms": {algo: {metric: stat, "curve": ...}}, ...}}}``."""

    def algo_stats(got):
        st = {**{m: seed_stat([g.get(m) for g in got]) for m in METRICS},
              "curve": mean_curve([g["curve"] for g in got])}
        explore = explore_stats(got, EXPLORE_METRICS)
        f = survival_stats(got)
        return {**st, **({"explore": explore} if explore else {}),
                **({"survival": f} if f else {})}

    def more(rs):
        row = {}
        if all("collection_curve" in r for r in rs):
            row["collection_avg_reward"] = seed_stat([np.mean(r["collection_curve"]) for r in rs])
            row["collection_final_reward"] = seed_stat([_last(r["collection_curve"]) for r in rs])
            row["collection_curve"] = mean_curve([r["collection_curve"] for r in rs])
        if all("action_distribution" in r for r in rs):
            dists = [np.asarray(r["action_distribution"]) for r in rs]
            row["action_distribution"] = dists[0].tolist()  # the first seed's, as Fig. 4(a)
            row["behavior_tv_distance"] = seed_stat([_mean_tv(d) for d in dists])
        if all("embedded" in r for r in rs):
            row["embedded"] = rs[0]["embedded"]
        return row

    return tables(experiments, results, algo_stats, more)


def _last(curve, fraction: float = FINAL_FRACTION) -> float:
    """The mean over the last ``fraction`` of a curve's episodes (the final reward's window)."""
    c = np.asarray(curve, float)
    return float(c[int(np.floor(len(c) * (1 - fraction))):].mean())


def _mean_tv(dist) -> float:
    """Mean pairwise total-variation distance between the behaviors' action distributions."""
    d = np.asarray(dist)
    pairs = [0.5 * np.abs(d[i] - d[j]).sum() for i in range(len(d)) for j in range(i + 1, len(d))]
    return float(np.mean(pairs)) if pairs else 0.0


# ---- claims -------------------------------------------------------------------------------


def paired(a, b, what: str) -> dict:
    """A comparison of two per-seed samples of the same seeds (verdict set by :func:`claims`
    from the family's Holm-adjusted p)."""
    return stats.paired(a, b, what)


def welch(a, b, what: str) -> dict:
    """Welch's unpaired test, ruled alone (for samples that share no seeds)."""
    row = stats.welch(a, b, what)
    return {**row, "verdict": stats.verdict(row["a_mean"], row["b_mean"], row["p"])}


def combine(parts: list[dict]) -> str:
    verdicts = [p["verdict"] for p in parts]
    if not verdicts:
        return "inconclusive"
    if "not reproduced" in verdicts:
        return "not reproduced"
    return "reproduced" if all(v == "reproduced" for v in verdicts) else "inconclusive"


def _seeds(summary, exp, cond, algo, metric, sign=1.0, explore=False):
    try:
        st = summary[exp][cond]["algorithms"][algo]
        vals = (st["explore"] if explore else st)[metric]["per_seed"]
    except KeyError:
        return []
    return [None if v is None else sign * v for v in vals]


def claims(s: dict) -> list[dict]:
    """C1-C10 as lists of comparisons, ruled together (one family: Holm over all of them)."""
    out = []

    def claim(cid, text, paper, parts):
        out.append({"id": cid, "claim": text, "paper": paper, "comparisons": parts})

    R, S = "final_avg_reward", "first_censored_steps"
    if "fig4a" in s:
        tv = s["fig4a"]["n=4"]["behavior_tv_distance"]
        vals = tv["per_seed"]
        part = {**paired(vals, [0.1] * len(vals), "mean pairwise TV distance vs 0.1"),
                "test": "one-sample t vs 0.1"}
        part["rule"] = "the behaviors' action distributions differ by more than 0.1 (TV)"
        claim("C1", "behaviors act differently", "Fig. 4(a): visibly different", [part])
    if "fig4b" in s:
        row = s["fig4b"]["n=4"]
        coll = row.get("collection_final_reward", {}).get("per_seed", [])
        claim("C2", "MBMARL beats the collection DQN", "Fig. 4(b): 0 to +5 vs fluctuating",
              [paired(_seeds(s, "fig4b", "n=4", MBMARL, R), coll,
                      "MBMARL vs collection, both over their last 20 % of episodes")])
    if "fig4c" in s:
        levels = [b for b in (3, 4, 5, 6) if f"behaviors={b}" in s["fig4c"]]
        claim("C3", "more behaviors >= fewer (interval 50)", "Fig. 4(c): slightly higher",
              [stats.trend(levels, [_seeds(s, "fig4c", f"behaviors={b}", MBMARL, R)
                                    for b in levels],
                           f"final reward's trend over {levels[0]}-{levels[-1]} behaviors "
                           "(slope per behavior)")])
    if "fig5" in s:
        parts = []
        for n in (2, 4, 6):
            c = f"n={n}"
            for a, b in ((MBMARL, MAAC), (MAAC, REINFORCE), (MBMARL, REINFORCE)):
                parts.append(paired(_seeds(s, "fig5", c, a, R), _seeds(s, "fig5", c, b, R),
                                    f"{c}: {a} vs {b}"))
        claim("C4", "MBMARL > MAAC > REINFORCE for 2, 4, 6 agents", "Fig. 5", parts)
        claim("C5", "MBMARL > BCQ (multi-behavior helps)", "Fig. 5",
              [paired(_seeds(s, "fig5", f"n={n}", MBMARL, R),
                      _seeds(s, "fig5", f"n={n}", BCQ, R), f"n={n}: MBMARL vs BCQ")
               for n in (2, 4, 6)])
    if "fig6" in s:
        def drop(algo):
            hi = _seeds(s, "fig6", "p=0.2", algo, R)
            lo = _seeds(s, "fig6", "p=0.8", algo, R)
            pairs = zip(hi, lo, strict=True)
            return [None if a is None or b is None else -(a - b) for a, b in pairs]

        claim("C6", "MBMARL less hurt by communication loss than MAAC", "Fig. 6",
              [paired(drop(MBMARL), drop(MAAC),
                      "-(reward at p 0.2 - reward at p 0.8): MBMARL vs MAAC")])
    if "fig7ab" in s or "fig7c" in s:
        parts = []
        if "fig7ab" in s:
            parts.append(paired(_seeds(s, "fig7ab", "interval=2", MBMARL, R),
                                _seeds(s, "fig7ab", "interval=50", MBMARL, R),
                                "reward: interval 2 vs 50"))
            parts.append(paired(_seeds(s, "fig7ab", "interval=50", MBMARL, S),
                                _seeds(s, "fig7ab", "interval=2", MBMARL, S),
                                "steps to source (failures at limit): interval 50 vs 2"))
        if "fig7c" in s:
            for b in (3, 4, 5):
                parts.append(paired(_seeds(s, "fig7c", f"behaviors={b},p=0.8", MBMARL, S),
                                    _seeds(s, "fig7c", f"behaviors={b},p=0.2", MBMARL, S),
                                    f"steps to source (failures at limit), {b} behaviors: "
                                    "p 0.8 vs 0.2"))
        claim("C7", "larger interval: less reward, more steps; better link: fewer steps",
              "Fig. 7(a-c)", parts)
    if "table_ga" in s:
        parts = [paired(_seeds(s, "table_ga", "n=4", MBMARL, m, explore=e),
                        _seeds(s, "table_ga", "n=4", GRADIENT, m, explore=e),
                        f"{m}{' (eps)' if e else ''}: MBMARL vs gradient")
                 for e in (False, True) for m in ("success_rate", "agent_success_rate")]
        claim("C8", "MBMARL finds the source more often than gradient ascent (same agents)",
              "93/100 vs 27/100 trials; 389 vs 643 steps", parts)
    if "fig8" in s:
        parts = []
        for n in (4, 6):
            for other in (MAAC, REINFORCE):
                parts.append(paired(_seeds(s, "fig8", f"n={n}", MBMARL, R),
                                    _seeds(s, "fig8", f"n={n}", other, R),
                                    f"n={n}: MBMARL vs {other}"))
        parts.append(paired(_seeds(s, "fig8", "behaviors=3", MBMARL, S),
                            _seeds(s, "fig8", "behaviors=5", MBMARL, S),
                            "steps (failures at limit): 3 vs 5 behaviors (fewer with more)"))
        claim("C9", "environment 2: MBMARL > MAAC, REINFORCE; more behaviors fewer steps",
              "Fig. 8; 54.7 / 39.8 / 32.4 steps", parts)
    if "fig10" in s:
        claim("C10", "multi-behavior escapes the trap where the single behavior fails",
              "Fig. 10: single behavior trapped by green",
              [paired(_seeds(s, "fig10", st, MBMARL, "success_rate", explore=e),
                      _seeds(s, "fig10", st, BCQ, "success_rate", explore=e),
                      f"{st} start: success{' (eps)' if e else ''} MBMARL vs BCQ")
               for e in (False, True) for st in ("blue", "green")])
    flat = [p for c in out for p in c["comparisons"]]
    ruled = iter(stats.rule_family(flat))
    for c in out:
        c["comparisons"] = [next(ruled) for _ in c["comparisons"]]
        c["verdict"] = combine(c["comparisons"])
    return out


# ---- files --------------------------------------------------------------------------------


def _compared(p: dict) -> str:
    n = p["n"] if isinstance(p["n"], list) else [p["n"], p["n"]]
    if p["a_mean"] is None or p["b_mean"] is None:
        return f"{p['comparison']}: no values (n = {n[0]} vs {n[1]} seeds)"
    if p["p"] is None:
        return f"{p['comparison']}: {p['a_mean']:.3g} vs {p['b_mean']:.3g} (n={n})"
    holm = "" if p.get("p_holm") is None else f", Holm p={p['p_holm']:.2g}"
    return (f"{p['comparison']}: {p['a_mean']:.3g} vs {p['b_mean']:.3g} ({p['test']}, "
            f"p={p['p']:.2g}{holm})")


def _figures(s: dict, out, limits=None) -> dict:
    from mbmarl.reporting.plots import plot_action_distributions, plot_curves

    figs = {}
    limits = limits or {}
    fig_dir = out / "figures"
    for exp, table in s.items():
        if exp == "embedded":
            continue
        if exp == "fig4a":
            d = table["n=4"].get("action_distribution")
            if d:
                names = [f"a{i}" for i in range(len(d[0]))]
                figs[exp] = plot_action_distributions(d, names, fig_dir / "fig4a.png")
            continue
        curves = {}
        for cond, row in table.items():
            for a, st in row["algorithms"].items():
                if st["curve"]:
                    curves[f"{a} {cond}"] = [st["curve"]["mean"]]
            if exp == "fig4b" and row.get("collection_curve"):
                curves[f"collection DQN {cond}"] = [row["collection_curve"]["mean"]]
        if curves:
            figs[exp] = plot_curves(curves, fig_dir / f"{exp}.png",
                                    "average reward per agent per step", EXPERIMENTS[exp][0])
        f = plot_survival(table, limits.get(exp, MAX_STEPS), fig_dir / f"{exp}-survival.png",
                          f"{exp}: f(t)")
        if f is not None:  # cells made before f(t) existed have none
            figs[f"{exp}-survival"] = f
    return {k: str(v.relative_to(out)) for k, v in figs.items()}


def write_report(experiments: dict, results: dict, scale, out, note: str | None = None) -> dict:
    from mbmarl.artifacts.folders import write_json

    s = summarize(experiments, results)
    cl = claims(s)
    limits = {e: int(next(iter(c.values()))[0].config.get("max_steps", MAX_STEPS))
              for e, c in experiments.items()}
    figs = _figures(s, out, limits)
    doc = {"scale": scale.name, "seeds": scale.seeds, "experiments": s, "claims": cl,
           "left_out": LEFT_OUT, "figures": figs}
    write_json(out / "results.json", doc, indent=1)
    lines = [f"# Reproduction report (scale `{scale.name}`)", "", *([note, ""] if note else []),
             __doc__.split("\n\n", 1)[1].strip(), "", "## Claims", "",
             "| id | claim | paper | ours | verdict |", "| --- | --- | --- | --- | --- |"]
    for c in cl:
        ours = "; ".join(_compared(p) for p in c["comparisons"]) or "-"
        lines.append(f"| {c['id']} | {c['claim']} | {c['paper']} | {ours} | **{c['verdict']}** |")
    lines += ["", "## Experiments", ""]
    for exp, table in s.items():
        lines += [f"### {exp}: {EXPERIMENTS[exp][0]}", ""]
        if exp in figs:
            lines += [f"![{exp}]({figs[exp]})", ""]
        if f"{exp}-survival" in figs:
            lines += [f"![{exp} f(t)]({figs[exp + '-survival']})", ""]
        lines += ["| condition | algorithm | final reward | success (any) | success (per agent) "
                  "| steps (successes only) | steps (failures at limit) | eps: success (any) "
                  "| eps: success (per agent) | eps: steps (successes only) "
                  "| eps: steps (failures at limit) |", "| --- " * 11 + "|"]
        for cond, row in table.items():
            for a, st in row["algorithms"].items():
                eps = st.get("explore") or {}
                lines.append(f"| {cond} | {a} | " + " | ".join(fmt_stat(st[m]) for m in METRICS)
                             + " | " + " | ".join(fmt_stat(eps.get(m)) for m in EXPLORE_METRICS)
                             + " |")
            if "collection_avg_reward" in row and exp == "fig4b":
                lines.append(f"| {cond} | collection DQN (mean over all episodes; last 20 %: "
                             f"{fmt_stat(row['collection_final_reward'])}) | "
                             f"{fmt_stat(row['collection_avg_reward'])} | | | | | | | | |")
            if "embedded" in row:
                e = row["embedded"]
                lines += ["", "| runtime | per decision (µs) | per mission (s) | success |",
                          "| --- | --- | --- | --- |"]
                for r in e["results"]:
                    us = f"{r['decision_us']:.1f}" if "decision_us" in r else "-"
                    ok = f"{r['successes']}/{r['trials']}" if "successes" in r else "-"
                    lines.append(f"| {r['runtime']} | {us} | {r['mission_s']:.4f} | {ok} |")
                lines.append(f"\nPaper: {e['paper']['seconds_per_mission']} s per mission on a "
                             f"{e['paper']['device']}; ours on {e['device']}.")
        lines.append("")
    lines += ["## Left out", ""] + [f"- {k}: {v}" for k, v in LEFT_OUT.items()]
    write_report_md(out, lines)
    return {"out": str(out), "claims": [{"id": c["id"], "verdict": c["verdict"]} for c in cl],
            "cells": len(results)}
