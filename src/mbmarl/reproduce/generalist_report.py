"""The generalist study's report, ruled by ``results/generalist/PLAN.md``: per controller the
protocol's numbers on the held-out fields and on the other test worlds (per seed: the mean
over the group's worlds; then mean, 95 % CI and n over seeds; greedy and with epsilon), the
planned comparisons (paired t over seeds, Wilcoxon beside it, Holm within each family G, H,
I), f(t) and the issue's targets.

Time to the source is the team's: the steps until the first agent found it, a failure counted
at the step limit.
"""

from __future__ import annotations

import numpy as np

from mbmarl.algos.registry import BELIEF_INPUT, GRADIENT, INFOTAXIS, MBMARL, RECURRENT
from mbmarl.reporting import stats
from mbmarl.reproduce.report_kit import (
    PROTOCOL_METRICS,
    PROTOCOLS,
    comparison_cells,
    fmt_ci,
    fmt_p,
    pair_by_seed,
    protocol_row,
    seed_stat,
    step_limit,
    survival_lines,
    survival_stats,
    write_report_md,
)

MB_FAMILY, MB_DEFAULT = "MBMARL (family)", "MBMARL (default field)"
LEARNED = (RECURRENT, BELIEF_INPUT, MB_FAMILY)
CONTROLLERS = (*LEARNED, MB_DEFAULT, INFOTAXIS, GRADIENT)
GROUPS = {"held-out": lambda w: w.startswith("held-out"),
          "other": lambda w: not w.startswith("held-out")}


def _name(condition: str, algo: str) -> str | None:
    if condition.startswith("mbmarl @"):
        return (MB_FAMILY if "family" in condition else MB_DEFAULT) if algo == MBMARL else None
    if condition.startswith("memory @"):
        return algo if algo in (RECURRENT, BELIEF_INPUT) else None
    return algo if algo in (INFOTAXIS, GRADIENT) else None


def _finished(experiments: dict, results: dict):
    """``(condition, cell, result)`` of every planned cell that has a result."""
    for conditions in experiments.values():
        for condition, cells in conditions.items():
            for cell in cells:
                if cell.key in results:
                    yield condition, cell, results[cell.key]


def rows(experiments: dict, results: dict) -> dict:
    """``{controller: {seed: {world: protocol row}}}`` from the finished cells."""
    out: dict = {c: {} for c in CONTROLLERS}
    for condition, cell, res in _finished(experiments, results):
        if cell.kind == "transfer":
            per_world = res["worlds"].items()
        else:  # a searcher cell: its own world
            per_world = [(condition.split(" @ ", 1)[1], res["algorithms"])]
        for world, algos in per_world:
            for algo, row in algos.items():
                name = _name(condition, algo)
                if name is not None:
                    out[name].setdefault(cell.seed, {})[world] = row
    return out


def _group_worlds(table: dict, group: str) -> set:
    """Every world of the group that any finished cell reports."""
    return {w for seeds in table.values() for by in seeds.values() for w in by
            if GROUPS[group](w)}


def per_seed(table: dict, controller: str, group: str, metric: str, explore: bool) -> dict:
    """``{seed: the metric averaged over the group's worlds}`` (seeds with every world)."""
    worlds = _group_worlds(table, group)
    out = {}
    for seed, by in table.get(controller, {}).items():
        got = [protocol_row(by[w], explore).get(metric) for w in worlds if w in by]
        if len(got) == len(worlds) and got and None not in got:
            out[seed] = float(np.mean(got))
    return out


def _f_of_t(table: dict, controller: str, group: str):
    """f(t) per seed averaged over the group's worlds (greedy); mean and 95 % CI over seeds."""
    worlds = _group_worlds(table, group)
    per = []
    for by in table.get(controller, {}).values():
        got = [by[w].get("survival") for w in worlds if w in by]
        if worlds and len(got) == len(worlds) and all(got):  # as per_seed: every world
            per.append({"survival": np.mean(np.asarray(got, float), axis=0).tolist()})
    return survival_stats(per) if per else None


def summarize(experiments: dict, results: dict) -> dict:
    table = rows(experiments, results)
    s = {"controllers": {}, "survival": {}}
    for c in CONTROLLERS:
        s["controllers"][c] = {g: {p: {m: seed_stat(list(per_seed(table, c, g, m, e).values()))
                                       for m, _ in PROTOCOL_METRICS} for p, e in PROTOCOLS}
                               for g in GROUPS}
        for g in GROUPS:
            f = _f_of_t(table, c, g)
            if f:
                s["survival"].setdefault(g, {})[c] = f
    s["worlds"] = {c: {w: {p: protocol_row(row, e).get("agent_success_rate")
                           for p, e in PROTOCOLS}
                       for w, row in _pooled_worlds(table, c).items()} for c in CONTROLLERS}
    return s, table


def _pooled_worlds(table, controller) -> dict:
    """Per world: the protocol rows of every seed averaged (for the per-world table)."""
    by_world: dict = {}
    for by in table.get(controller, {}).values():
        for w, row in by.items():
            by_world.setdefault(w, []).append(row)
    out = {}
    for w, rs in sorted(by_world.items()):
        eps = [protocol_row(r, True).get("agent_success_rate") for r in rs]
        out[w] = {"agent_success_rate": float(np.mean([r["agent_success_rate"] for r in rs])),
                  "explore": {"agent_success_rate": None if None in eps else float(np.mean(eps))}}
    return out




def hypotheses(table: dict) -> list[dict]:
    """PLAN.md's families: G (held-out fields), H (transfer of MBMARL), I (the other worlds:
    G's and H's comparisons again)."""
    def family(group):
        out = []
        for proto, e in PROTOCOLS:
            def succ(c, e=e):
                return per_seed(table, c, group, "agent_success_rate", e)

            def steps(c, e=e):
                return per_seed(table, c, group, "first_censored_steps", e)

            for c in LEARNED:
                out.append({"id": "vs-gradient", "protocol": proto, "controller": c, **pair_by_seed(
                    succ(c), succ(GRADIENT), f"{c} vs gradient ascent, per-agent success "
                    "(H: higher)")})
                out.append({"id": "vs-infotaxis", "protocol": proto, "controller": c,
                            **pair_by_seed(succ(c), succ(INFOTAXIS), f"{c} vs infotaxis, "
                                           "per-agent success (H: not lower)")})
                out.append({"id": "steps-vs-infotaxis", "protocol": proto, "controller": c,
                            **pair_by_seed(steps(INFOTAXIS), steps(c), f"{INFOTAXIS}'s steps vs "
                                    f"{c}'s, failures at the limit (H: {c} lower)")})
        return out

    def transfer(group):
        return [{"id": "family-vs-default", "protocol": proto, "controller": MB_FAMILY,
                 **pair_by_seed(per_seed(table, MB_FAMILY, group, "agent_success_rate", e),
                         per_seed(table, MB_DEFAULT, group, "agent_success_rate", e),
                         "MBMARL trained on the family vs on the default field, per-agent "
                         "success (H: higher)")} for proto, e in PROTOCOLS]

    out = []
    for fam, rows_ in (("G", family("held-out")), ("H", transfer("held-out")),
                       ("I", family("other") + transfer("other"))):
        for r in stats.rule_family(rows_):
            if r["id"] == "vs-infotaxis" and None not in (r["a_mean"], r["b_mean"]):
                # "not lower": met unless infotaxis is shown higher
                shown_lower = r["verdict"] == "not reproduced"
                r["verdict"] = ("not met (infotaxis higher)" if shown_lower else
                                "met" if r["a_mean"] >= r["b_mean"] else
                                "not shown (mean below infotaxis's)")
            out.append({"family": fam, **r})
    return out


def targets(s: dict) -> dict:
    """The issue's targets on the held-out fields, greedy: per-agent success at least
    infotaxis's and above gradient ascent's with the 95 % CIs apart; steps below infotaxis's."""
    held = {c: s["controllers"][c]["held-out"]["greedy"] for c in CONTROLLERS}

    def lo_hi(st):
        m, h = st.get("mean"), st.get("ci95")
        return (None, None) if m is None or h is None else (m - h, m + h)

    out = {}
    for c in LEARNED:
        a = held[c]["agent_success_rate"]
        g, i = held[GRADIENT]["agent_success_rate"], held[INFOTAXIS]["agent_success_rate"]
        a_lo, _ = lo_hi(a)
        _, g_hi = lo_hi(g)
        steps, info_steps = held[c]["first_censored_steps"], held[INFOTAXIS]["first_censored_steps"]
        out[c] = {
            "at_least_infotaxis": None if a["mean"] is None or i["mean"] is None
            else a["mean"] >= i["mean"],
            "cis_apart_above_gradient": None if a_lo is None or g_hi is None else a_lo > g_hi,
            "steps_below_infotaxis": None if steps["mean"] is None or info_steps["mean"] is None
            else steps["mean"] < info_steps["mean"],
        }
    return out



TRAIN_TAIL = 100  # the last training episodes whose success is shown


def training_world(experiments: dict, results: dict) -> dict:
    """Exploratory (not in the plan): each learner in the world it trained in, from the run's
    own evaluation inside its transfer cell (the family's train split, one field drawn per
    episode; the default field for MBMARL trained there), by the protocol, and the share of
    its last :data:`TRAIN_TAIL` training episodes in which any agent found the source (the
    learners with memory; MBMARL's 60 online episodes are too few to show it)."""
    per: dict = {}
    for condition, cell, res in _finished(experiments, results):
        if cell.kind != "transfer":
            continue
        for algo, row in res.get("algorithms", {}).items():
            name = _name(condition, algo)
            if name is None:
                continue
            curve = row.get("success_curve") or []
            late = float(np.mean(curve[-TRAIN_TAIL:])) if len(curve) > TRAIN_TAIL else None
            got = per.setdefault(name, {"greedy": [], "epsilon": [], "training": []})
            for p, e in PROTOCOLS:
                got[p].append(protocol_row(row, e).get("agent_success_rate"))
            got["training"].append(late)
    return {c: {k: seed_stat(v) for k, v in per[c].items()}
            for c in (*LEARNED, MB_DEFAULT) if c in per}


def _figures(s: dict, limit: int, out) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (out / "figures").mkdir(parents=True, exist_ok=True)
    figs = {}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, (g, _) in zip(axes, GROUPS.items(), strict=True):
        x = np.arange(len(CONTROLLERS))
        for k, (p, _) in enumerate(PROTOCOLS):
            st = [s["controllers"][c][g][p]["agent_success_rate"] for c in CONTROLLERS]
            m = [v["mean"] if v["mean"] is not None else np.nan for v in st]
            h = [v["ci95"] or 0 for v in st]
            ax.bar(x + (k - 0.5) * 0.38, m, 0.38, yerr=h, capsize=3, label=p)
        ax.set_xticks(x, CONTROLLERS, rotation=30, ha="right", fontsize=7)
        ax.set_title(f"{g} worlds")
    axes[0].set_ylabel("per-agent success (mean ± 95 % CI over seeds)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "figures" / "success.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    figs["success"] = str(path.relative_to(out))
    for g, curves in s["survival"].items():
        fig, ax = plt.subplots(figsize=(6, 4))
        survival_lines(ax, curves.items(), limit)
        ax.set_ylabel("f(t): agents not at the source")
        ax.set_title(f"{g} worlds, greedy")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / "figures" / f"survival-{g}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figs[f"survival-{g}"] = str(path.relative_to(out))
    return figs


# Written before any cell was read (a review of the study's code path): what the protocol and
# the worlds mean for the comparisons, whatever the numbers turn out to be.
CAVEATS = [
    "- **Epsilon rows**: the random move (5 % of decisions) replaces the controller's choice "
    "without telling it, the rule of every study here. Controllers that remember their own "
    "last move (the recurrent and belief-input policies read it, gradient ascent steps back "
    "along it) remember the move they chose, not the one made; infotaxis (a belief from "
    "readings) and MBMARL (no memory of moves) are not affected. The greedy rows are free of "
    "it.",
    "- **Other worlds**: the two CSV clouds and survey-c are irregular point clouds; their step "
    "and detection range come from their median spacing (1.55 to 1.75 m and twice that, "
    "against the family's 2 m and 4 m), and about 27 % of all moves from their points land on "
    "the point they left (4 % on the lattice fields, walls only). Infotaxis plans on where "
    "moves land (its map), gradient ascent treats a move that does not move as blocked, and "
    "the learners met such moves only at walls in training: the 'other' group mixes transfer "
    "to new plumes with these differences of sampling.",
]


def write_report(experiments: dict, results: dict, scale, out, missing=None) -> dict:
    from mbmarl.artifacts.folders import write_json
    from mbmarl.reproduce import generalist

    s, table = summarize(experiments, results)
    hyp = hypotheses(table)
    if missing:
        hyp = [{**h, "verdict": f"{h['verdict']} (partial)"} for h in hyp]
    figs = _figures(s, step_limit(experiments), out)
    tg = targets(s)
    home = training_world(experiments, results)
    doc = {"study": "generalist", "scale": scale.name, "plan": "PLAN.md", "summary": s,
           "hypotheses": hyp, "targets": tg, "figures": figs, "missing_cells": missing or [],
           "exploratory": {"training_world": home}}
    write_json(out / "results.json", doc, indent=1)
    lines = [f"# Generalist study (scale `{scale.name}`)", "", generalist.__doc__.strip(), "",
             "Ruled by [PLAN.md](PLAN.md), frozen before any cell ran. Verdicts use the paired "
             "t-test's Holm-adjusted p within each family; the Wilcoxon signed-rank p is "
             "beside it. Anything not in the plan is exploratory.", ""]
    if missing:
        lines += [f"**Partial report**: {len(missing)} planned cells are missing (not run yet "
                  "or damaged). Every number below is over the finished cells only; nothing is "
                  "decided until the plan's cells are all in.", ""]
    head = [f"{p}: {n}" for p, _ in PROTOCOLS for _, n in PROTOCOL_METRICS]
    for g in GROUPS:
        lines += [f"## {g} worlds", "", "| controller | " + " | ".join(head) + " |",
                  "| --- | " + " | ".join("---" for _ in head) + " |"]
        for c in CONTROLLERS:
            st = s["controllers"][c][g]
            lines.append(f"| {c} | " + " | ".join(fmt_ci(st[p][m]) for p, _ in PROTOCOLS
                                                  for m, _ in PROTOCOL_METRICS) + " |")
        lines.append("")
    lines += [f"![success]({figs['success']})", "", "## Planned comparisons", "",
              "| family | protocol | comparison | A | B | wins/losses | p | Wilcoxon p | Holm p "
              "| verdict |", "| " + " | ".join("---" for _ in range(10)) + " |"]
    for h in hyp:
        lines.append(f"| {h['family']} | {h['protocol']} | {h['comparison']} | "
                     f"{comparison_cells(h)} | {h['verdict']} |")
    lines += ["", "'reproduced': A above B at Holm p < 0.05; 'not reproduced': A below B. For "
              "the steps rows A is infotaxis's, so 'reproduced' reads: the learner is faster.",
              "", "## The issue's targets (held-out fields, greedy)", "",
              "| controller | at least infotaxis | above gradient, CIs apart | steps below "
              "infotaxis |", "| --- | --- | --- | --- |"]
    yn = {True: "yes", False: "no", None: "-"}
    for c, t in tg.items():
        lines.append(f"| {c} | {yn[t['at_least_infotaxis']]} | "
                     f"{yn[t['cis_apart_above_gradient']]} | {yn[t['steps_below_infotaxis']]} |")
    worlds = sorted({w for c in CONTROLLERS for w in s["worlds"][c]})
    lines += ["", "## Per world (per-agent success, greedy / epsilon, mean over seeds)", "",
              "| controller | " + " | ".join(worlds) + " |",
              "| --- | " + " | ".join("---" for _ in worlds) + " |"]
    for c in CONTROLLERS:
        got = s["worlds"][c]
        lines.append(f"| {c} | " + " | ".join(
            " / ".join("-" if got[w][p] is None else f"{got[w][p]:.2f}" for p, _ in PROTOCOLS)
            if w in got else "-"
            for w in worlds) + " |")
    for g in s["survival"]:
        lines += ["", f"## f(t), {g} worlds", "", f"![f(t)]({figs[f'survival-{g}']})"]
    lines += ["", "## Where they trained (exploratory, not in the plan)", "",
              "Each learner in the world it trained in (the family's train split, a field drawn "
              "per episode; the default field for MBMARL trained there), from the run's own "
              "evaluation inside its cell: the same protocol and trials, per-agent success "
              f"(mean ± 95 % CI over seeds), and the share of the last {TRAIN_TAIL} training "
              "episodes in which any agent found the source. No test is made on it.", "",
              "| controller | greedy: per agent | epsilon: per agent | training: any agent, "
              f"last {TRAIN_TAIL} episodes |", "| --- | --- | --- | --- |"]
    for c, st in home.items():
        lines.append(f"| {c} | {fmt_ci(st['greedy'])} | {fmt_ci(st['epsilon'])} | "
                     f"{fmt_ci(st['training']) if st['training']['n'] else '-'} |")
    lines += ["", "## Reading the rows", "", *CAVEATS]
    write_report_md(out, lines)
    return {"out": str(out), "cells": len(results),
            "answers": [f"{h['family']} ({h['protocol']}) {h['comparison']}: {h['verdict']} "
                        f"(Holm p {fmt_p(h['p_holm'])})" for h in hyp]}
