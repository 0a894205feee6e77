"""The science study's report: one table per question, every controller under the same
protocol (greedy and with epsilon on actions, per-agent and any-agent success, steps to the
source among the successes and with failures counted at the step limit, revisits), mean and
95 % CI over seeds.

Answer rule (stated in the report): every comparison is between cells of the same seeds (a
seed's controllers share its data set, behaviors and evaluation starts; a question's
conditions run on the same seeds), so it is a **paired t-test** on the per-seed per-agent
success rates (the Wilcoxon signed-rank p beside it). Each question's comparisons (greedy and
epsilon together) form a family, ruled on **Holm-adjusted** p-values (the raw p beside them):
"A beats B" when the adjusted p < 0.05 with A's mean above; "B beats A" the other way; "no
difference shown" otherwise. Against the baselines (``fields``, ``robust``, ``target``,
``fresh``) the answer also says whether the two 95 % CIs are apart (the preset's target).
"""

from __future__ import annotations

import numpy as np

from mbmarl.algos.registry import BCQ, BEST_BEHAVIOR, GRADIENT, INFOTAXIS, MBMARL, RANDOM_SWITCH
from mbmarl.core.metrics import mean_ci
from mbmarl.reporting import stats
from mbmarl.reproduce.report_kit import (
    comparison_cells,
    explore_stats,
    fmt_stat,
    plot_survival,
    seed_stat,
    survival_stats,
    tables,
    write_report_md,
)
from mbmarl.reproduce.science import EXPERIMENTS
from mbmarl.settings.defaults import MAX_STEPS

METRICS = ("agent_success_rate", "success_rate", "mean_steps", "median_steps",
           "first_censored_steps", "revisit_fraction")
SHOWN = (("agent_success_rate", "per agent"), ("success_rate", "any agent"),
         ("mean_steps", "mean steps (successes)"),
         ("first_censored_steps", "mean steps (failures at limit)"),
         ("revisit_fraction", "revisits"))


def summarize(experiments: dict, results: dict) -> dict:
    def algo_stats(got):
        st = {m: seed_stat([g.get(m) for g in got]) for m in METRICS}
        explore = explore_stats(got, METRICS)
        f = survival_stats(got)
        return {**st, **({"explore": explore} if explore else {}),
                **({"survival": f} if f else {})}

    def more(rs):
        beh = [r.get("behaviors") or {} for r in rs]
        agreement = [np.mean(b["noise_agreement"]) if b.get("noise_agreement") else None
                     for b in beh]
        return {"bcq_success_rate": seed_stat([b.get("bcq_success_rate") for b in beh]),
                "noise_agreement": seed_stat(agreement)}

    return tables(experiments, results, algo_stats, more)


def _seeds(row, algo, explore: bool):
    st = row["algorithms"].get(algo, {})
    st = st.get("explore", {}) if explore else st
    return st.get("agent_success_rate", {}).get("per_seed", [])


def _say(w: dict, a: str, b: str) -> str:
    if w["p"] is None or w["verdict"] == "inconclusive":
        return f"no difference shown between {a} and {b}"
    return f"{a} beats {b}" if w["verdict"] == "reproduced" else f"{b} beats {a}"


def _apart(a, b) -> str:
    """Whether the 95 % CIs of two per-seed samples are apart (the preset target's rule)."""
    if len(a) < 2 or len(b) < 2:
        return "too few seeds for CIs"
    (ma, ha), (mb, hb) = mean_ci(a), mean_ci(b)
    return "95 % CIs apart" if ma - ha > mb + hb or mb - hb > ma + ha else "95 % CIs overlap"


def _unknown_plume(table: dict, explore: bool, how: str) -> list:
    """results/unknown-plume/PLAN.md's families: D, the searcher with the knobs withheld
    against gradient ascent (same cells); E, against the knobs given (same seeds, so the same
    starts)."""
    rows = []
    for cond, row in table.items():
        kind, _, field = cond.partition(" @ ")
        if kind != "withheld":
            continue
        mine, grad = _seeds(row, INFOTAXIS, explore), _seeds(row, GRADIENT, explore)
        w = stats.paired(mine, grad, f"{field}: withheld vs {GRADIENT} ({how})")
        rows.append(("unknown-plume (D)", w, ("withheld", GRADIENT, _apart(mine, grad))))
        given = table.get(f"given @ {field}")
        if given is not None:
            w = stats.paired(mine, _seeds(given, INFOTAXIS, explore),
                             f"{field}: withheld vs given ({how})")
            rows.append(("unknown-plume (E)", w, ("withheld", "given", None)))
    return rows


def answers(s: dict) -> list[dict]:
    """Per question: the comparisons that answer it (per-agent success, greedy and epsilon),
    paired over seeds, Holm within the question."""
    rows = []  # (question, comparison row, how to phrase it)
    for explore in (True, False):
        how = "epsilon" if explore else "greedy"
        if "selector" in s:
            row = s["selector"]["base"]
            for other in (RANDOM_SWITCH, BEST_BEHAVIOR, GRADIENT):
                w = stats.paired(_seeds(row, MBMARL, explore), _seeds(row, other, explore),
                                 f"{MBMARL} vs {other} ({how})")
                rows.append(("selector", w, (MBMARL, other, None)))
        for exp in ("robust", "target", "fresh", "fields"):
            for cond, row in s.get(exp, {}).items():
                # fresh: the planned family C (results/budget/PLAN.md) is MBMARL's four tests
                for method in (MBMARL,) if exp == "fresh" else (MBMARL, RANDOM_SWITCH):
                    for other in (GRADIENT, BCQ):
                        a, b = _seeds(row, method, explore), _seeds(row, other, explore)
                        w = stats.paired(a, b, f"{cond}: {method} vs {other} ({how})")
                        rows.append((exp, w, (method, other, _apart(a, b))))
        for cond, row in s.get(INFOTAXIS, {}).items():  # same starts, within the cell
            w = stats.paired(_seeds(row, INFOTAXIS, explore), _seeds(row, GRADIENT, explore),
                             f"{cond}: {INFOTAXIS} vs {GRADIENT} ({how})")
            rows.append((INFOTAXIS, w, (INFOTAXIS, GRADIENT, None)))
        rows += _unknown_plume(s.get("unknown-plume", {}), explore, how)
        for exp in ("filter", "noise", "data", "epochs"):
            if exp not in s:
                continue
            conds = list(s[exp])
            base = conds[0]  # the study lists the base condition first
            # the data and the epochs change plain BCQ too (the filter and the noise do not)
            algos = (MBMARL, RANDOM_SWITCH) + ((BCQ,) if exp in ("data", "epochs") else ())
            for algo in algos:
                for cond in conds:
                    if cond == base:
                        continue
                    w = stats.paired(_seeds(s[exp][cond], algo, explore),
                                     _seeds(s[exp][base], algo, explore),
                                     f"{algo}: {cond} vs {base} ({how})")
                    rows.append((exp, w, (cond, base, f"for {algo}")))
    out = []
    for q in dict.fromkeys(r[0] for r in rows):
        mine = [r for r in rows if r[0] == q]
        ruled = stats.rule_family([w for _, w, _ in mine])
        for (_, _, (a, b, more)), w in zip(mine, ruled, strict=True):
            said = _say(w, a, b)
            if more:
                said += f"; {more}" if not more.startswith("for ") else f" {more}"
            out.append({"question": q, **w, "answer": said})
    return out


def _figure(exp: str, table: dict, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(table)
    algos = list(table[conds[0]]["algorithms"])
    many = len(conds) > 6  # long condition names: one panel above the other, labels slanted
    fig, axes = (plt.subplots(2, 1, figsize=(max(11, 0.8 * len(conds)), 8.5), sharey=True)
                 if many else plt.subplots(1, 2, figsize=(11, 3.8), sharey=True))
    width = 0.8 / len(algos)
    for ax, explore in zip(axes, (False, True), strict=True):
        for j, a in enumerate(algos):
            st = [table[c]["algorithms"][a] for c in conds]
            st = [x.get("explore", {}) if explore else x for x in st]
            m = [x.get("agent_success_rate", {}).get("mean") or 0 for x in st]
            h = [x.get("agent_success_rate", {}).get("ci95") or 0 for x in st]
            ax.bar(np.arange(len(conds)) + j * width, m, width, yerr=h, label=a, capsize=2)
        ax.set_xticks(np.arange(len(conds)) + 0.4 - width / 2, conds, fontsize=8,
                      rotation=30 if many else 15, ha="right" if many else "center")
        ax.set_title("with epsilon on actions" if explore else "greedy")
    for ax in axes[: 2 if many else 1]:
        ax.set_ylabel("success per agent (mean, 95 % CI)")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{exp}: {EXPERIMENTS[exp][0]}")
    fig.tight_layout()
    path = out / "figures" / f"{exp}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(experiments: dict, results: dict, scale, out) -> dict:
    from mbmarl.artifacts.folders import write_json
    from mbmarl.reproduce import science

    s = summarize(experiments, results)
    ans = answers(s)
    figs = {e: str(_figure(e, t, out).relative_to(out)) for e, t in s.items()}
    for e, t in s.items():  # f(t) where the cells have it
        limit = int(next(iter(experiments[e].values()))[0].config.get("max_steps", MAX_STEPS))
        f = plot_survival(t, limit, out / "figures" / f"{e}-survival.png", f"{e}: f(t)")
        if f is not None:
            figs[f"{e}-survival"] = str(f.relative_to(out))
    doc = {"study": "science", "scale": scale.name, "experiments": s, "answers": ans,
           "figures": figs}
    write_json(out / "results.json", doc, indent=1)
    lines = [f"# Science study (scale `{scale.name}`)", "", science.__doc__.strip(), "",
             __doc__.split("\n\n", 1)[1].strip(), ""]
    lines += ["## Answers", "",
              "| question | comparison | A | B | wins/losses | paired t p | Wilcoxon p | "
              "Holm p | answer |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for a in ans:
        lines.append(f"| {a['question']} | {a['comparison']} | {comparison_cells(a)} | "
                     f"{a['answer']} |")
    for exp, table in s.items():
        lines += ["", f"## {exp}: {EXPERIMENTS[exp][0]}", "", f"![{exp}]({figs[exp]})", ""]
        if f"{exp}-survival" in figs:
            lines += ["f(t), the fraction of agents not yet at the source by step t (greedy; a "
                      "failed agent never leaves it):", "",
                      f"![{exp} f(t)]({figs[exp + '-survival']})", ""]
        eps = next((st["explore"]["epsilon"] for row in table.values()
                    for st in row["algorithms"].values() if "explore" in st), None)
        head = [n for _, n in SHOWN] + [f"ε {eps}: {n}" for _, n in SHOWN[:2]]
        lines += ["| condition | controller | " + " | ".join(head) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in head) + " |"]
        for cond, row in table.items():
            for a, st in row["algorithms"].items():
                cells = [fmt_stat(st[m]) for m, _ in SHOWN]
                cells += [fmt_stat(st.get("explore", {}).get(m)) for m, _ in SHOWN[:2]]
                lines.append(f"| {cond} | {a} | " + " | ".join(cells) + " |")
        lines.append("")
    write_report_md(out, lines)
    return {"out": str(out), "cells": len(results),
            "answers": [f"{a['comparison']}: {a['answer']}" for a in ans]}
