"""The budget study's report, ruled by ``results/budget/PLAN.md``: per controller and budget the
protocol's numbers (mean, 95 % CI, n and per-seed values; greedy and with epsilon), the
pre-registered hypotheses (paired t over seeds, Wilcoxon beside it, Holm over each family) and
figures on a log axis of episodes.

Time to the source is reported with the failures counted at the step limit (``censored``),
and as f(t) at the largest budget.
"""

from __future__ import annotations

import math

import numpy as np

from mbmarl.algos.registry import BCQ, BEST_BEHAVIOR, GRADIENT, MAAC, MBMARL, RANDOM_SWITCH
from mbmarl.core.metrics import mean_ci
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
    write_report_md,
)

FLAT = (RANDOM_SWITCH, BEST_BEHAVIOR, BCQ, GRADIENT)  # no online training: one evaluation


def _final_reward(curve, episodes: int, fraction: float = 0.2):
    """The paper's final reward at a budget: the mean over the last 20 % of its episodes."""
    c = curve[:episodes]
    if len(c) < episodes:
        return None
    return float(np.mean(c[int(math.floor(episodes * (1 - fraction))):]))


def budget_rows(cells, results, algo: str) -> dict:
    """``{episodes: [per-seed result of that moment]}`` of an online learner's cells (its
    milestones and its final evaluation), in the cells' order (each row names its seed)."""
    out: dict[int, list] = {}
    for c in cells:
        r = results[c.key]["algorithms"][algo]
        final = c.config["online_episodes"]
        moments = {int(k): v for k, v in (r.get("milestones") or {}).items()}
        moments[final] = r
        for ep, row in moments.items():
            out.setdefault(ep, []).append({**row, "seed": c.seed, "final_avg_reward":
                                           _final_reward(r["curve"], ep)})
    return dict(sorted(out.items()))


def _stats_of(rows, seeds) -> dict:
    out = {"seeds": list(seeds)}
    for proto, explore in PROTOCOLS:
        got = [protocol_row(r, explore) for r in rows]
        out[proto] = {m: seed_stat([g.get(m) for g in got]) for m, _ in PROTOCOL_METRICS}
    out["final_avg_reward"] = seed_stat([r.get("final_avg_reward") for r in rows])
    return out


def summarize(experiments: dict, results: dict) -> dict:
    s: dict = {"controllers": {}, "collection": {}, "seeds": {}, "survival": {}}
    for exp, conds in experiments.items():
        for cond, cells in conds.items():
            s["seeds"][f"{exp}: {cond}"] = [c.seed for c in cells]
            if exp == "collection":
                episodes = int(cond.split()[0])
                for algo in results[cells[0].key]["algorithms"]:
                    rows = [results[c.key]["algorithms"][algo] for c in cells]
                    s["collection"].setdefault(algo, {})[episodes] = _stats_of(
                        rows, [c.seed for c in cells])
                continue
            for algo in results[cells[0].key]["algorithms"]:
                rows = [results[c.key]["algorithms"][algo] for c in cells]
                if algo in FLAT:
                    s["controllers"][algo] = {"any": _stats_of(rows, [c.seed for c in cells])}
                else:
                    s["controllers"][algo] = {ep: _stats_of(rs, [r["seed"] for r in rs])
                                              for ep, rs in
                                              budget_rows(cells, results, algo).items()}
                f = [r.get("survival") for r in rows]
                if all(f):
                    m, h = mean_ci(np.array(f, float), axis=0)
                    s["survival"][algo] = {"mean": m.tolist(), "ci95": h.tolist()}
    return s


def _per_seed(s, algo, budget, proto, metric="agent_success_rate", where="controllers"):
    """``{seed: value}`` of a controller at a budget (``None``: no such cells)."""
    table = s[where].get(algo, {})
    st = table.get("any") or table.get(budget)
    if st is None:
        return None
    return dict(zip(st["seeds"], st[proto][metric]["per_seed"], strict=True))




def _trend(levels, per_level: list[dict], what: str) -> dict:
    seeds = sorted(set.intersection(*(set(d) for d in per_level)))
    return {**stats.trend(levels, [[d[k] for k in seeds] for d in per_level], what),
            "seeds": seeds}


def hypotheses(s: dict) -> list[dict]:
    """PLAN.md's families A and B (those whose cells are present), Holm within each family."""
    fam_a, fam_b = [], []
    mb = s["controllers"].get(MBMARL, {})
    budgets = sorted(k for k in mb if isinstance(k, int))
    for proto, _ in PROTOCOLS:
        if budgets:
            top = budgets[-1]
            for hid, other in (("A1", RANDOM_SWITCH), ("A2", BEST_BEHAVIOR), ("A3", BCQ),
                               ("A4", GRADIENT)):
                b = _per_seed(s, other, None, proto)
                if b is not None:
                    fam_a.append({"id": hid, "protocol": proto, **pair_by_seed(
                        _per_seed(s, MBMARL, top, proto), b,
                        f"MBMARL at {top} episodes vs {other}")})
            maac = s["controllers"].get(MAAC, {})
            shared = sorted(set(budgets) & {k for k in maac if isinstance(k, int)})
            if shared:
                at = shared[-1]
                fam_a.append({"id": "A5", "protocol": proto, **pair_by_seed(
                    _per_seed(s, MBMARL, at, proto), _per_seed(s, MAAC, at, proto),
                    f"MBMARL vs MAAC, both at {at} episodes")})
            if len(budgets) >= 2:
                fam_a.append({"id": "A6", "protocol": proto, **_trend(
                    [math.log10(b) for b in budgets],
                    [_per_seed(s, MBMARL, b, proto) for b in budgets],
                    f"MBMARL's trend over {budgets[0]}-{budgets[-1]} online episodes "
                    "(slope per decade)")})
        col = s["collection"]
        for hid, algo in (("B1", BCQ), ("B2", MBMARL)):
            levels = sorted(col.get(algo, {}))
            if len(levels) >= 2:
                fam_b.append({"id": hid, "protocol": proto, **_trend(
                    [math.log10(e) for e in levels],
                    [_per_seed(s, algo, e, proto, where="collection") for e in levels],
                    f"{algo}'s trend over {levels[0]}-{levels[-1]} collection episodes at "
                    "fixed updates (slope per decade)")})
    out = []
    for family, rows in (("A", fam_a), ("B", fam_b)):
        out += [{"family": family, **r} for r in stats.rule_family(rows)]
    return out






def _band(ax, label, table, stat):
    """Mean and 95 % band of ``stat(table[episodes])`` over the table's budgets."""
    eps = sorted(k for k in table if isinstance(k, int))
    m = np.array([stat(table[e])["mean"] or np.nan for e in eps])
    h = np.array([stat(table[e])["ci95"] or 0 for e in eps])
    ax.plot(eps, m, "o-", label=label)
    ax.fill_between(eps, m - h, m + h, alpha=0.2)


def _figure(s: dict, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    every = sorted({k for t in s["controllers"].values() for k in t if isinstance(k, int)})
    lims = (every[0] / 1.5, every[-1] * 1.5) if every else (1, 10)
    for ax, (proto, _) in zip(axes[:2], PROTOCOLS, strict=True):
        for algo, table in s["controllers"].items():
            if "any" in table:
                st = table["any"][proto]["agent_success_rate"]
                if st["mean"] is None:
                    continue
                ax.axhline(st["mean"], ls="--", lw=1, label=f"{algo} (no online training)",
                           color=f"C{list(s['controllers']).index(algo)}")
                continue
            _band(ax, algo, table, lambda st, proto=proto: st[proto]["agent_success_rate"])
        ax.set_xscale("log")
        ax.set_xlim(*lims)
        ax.set_xlabel("online episodes")
        ax.set_ylabel("success per agent (mean, 95 % CI)")
        ax.set_title(proto)
    ax = axes[2]
    for algo, table in s["controllers"].items():
        if any(isinstance(k, int) for k in table):
            _band(ax, algo, table, lambda st: st["final_avg_reward"])
    ax.set_xscale("log")
    ax.set_xlim(*lims)
    ax.set_xlabel("online episodes")
    ax.set_ylabel("final reward (last 20 % of episodes)")
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    path = out / "figures" / "budget.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _survival_figure(s: dict, limit: int, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    survival_lines(ax, s["survival"].items(), limit, alpha=0.2)
    ax.set_ylabel("f(t): agents not at the source (greedy)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "figures" / "survival.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(experiments: dict, results: dict, scale, out, missing=None) -> dict:
    from mbmarl.artifacts.folders import write_json
    from mbmarl.reproduce import budget

    s = summarize(experiments, results)
    hyp = hypotheses(s)
    if missing:  # nothing is decided before the plan's cells are all in
        hyp = [{**h, "verdict": f"{h['verdict']} (partial)"} for h in hyp]
    figs = {"budget": str(_figure(s, out).relative_to(out))}
    limit = step_limit(experiments)
    if s["survival"]:
        figs["survival"] = str(_survival_figure(s, limit, out).relative_to(out))
    doc = {"study": "budget", "scale": scale.name, "plan": "PLAN.md", "summary": s,
           "hypotheses": hyp, "figures": figs, "missing_cells": missing or []}
    write_json(out / "results.json", doc, indent=1)
    lines = [f"# Budget study (scale `{scale.name}`)", "", budget.__doc__.strip(), "",
             "Ruled by [PLAN.md](PLAN.md), committed before any cell ran. Verdicts use the "
             "paired t-test's Holm-adjusted p within each family; the Wilcoxon signed-rank p "
             "is beside it. Anything not in the plan is exploratory.", ""]
    if missing:
        lines += [f"**Partial report**: {len(missing)} planned cells are missing, not run "
                  "yet or damaged (seed: setting): " + "; ".join(missing) + ". Every number "
                  "below is over the finished cells only; a hypothesis is decided only by the "
                  "full plan.",
                  ""]
    lines += [
             "## Hypotheses", "",
             "| id | protocol | comparison | test | A | B | wins/losses | p | Wilcoxon p | "
             "Holm p | verdict |", "| " + " | ".join("---" for _ in range(11)) + " |"]
    for h in hyp:
        lines.append(f"| {h['id']} | {h['protocol']} | {h['comparison']} | {h['test']} | "
                     f"{comparison_cells(h)} | {h['verdict']} |")
    lines += ["", "A trend's A is the mean per-seed slope of per-agent success per decade of "
              "episodes (B: 0). A verdict 'reproduced' reads: A above B; 'not reproduced': A "
              "below B.", "", f"![budget]({figs['budget']})", ""]
    head = [f"{p}: {n}" for p, _ in PROTOCOLS for _, n in PROTOCOL_METRICS]
    lines += ["## Per controller and online budget", "",
              "| controller | episodes | " + " | ".join(head) + " | final reward |",
              "| --- | --- | " + " | ".join("---" for _ in head) + " | --- |"]
    for algo, table in s["controllers"].items():
        for ep, st in table.items():
            cells = [fmt_ci(st[p][m]) for p, _ in PROTOCOLS for m, _ in PROTOCOL_METRICS]
            label = "(no online training)" if ep == "any" else str(ep)
            lines.append(f"| {algo} | {label} | " + " | ".join(cells) +
                         f" | {fmt_ci(st['final_avg_reward'])} |")
    if s["collection"]:
        lines += ["", "## Per controller and collection budget (fixed BCQ updates)", "",
                  "| controller | collection episodes | " + " | ".join(head) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in head) + " |"]
        for algo, table in s["collection"].items():
            for ep, st in table.items():
                cells = [fmt_ci(st[p][m]) for p, _ in PROTOCOLS for m, _ in PROTOCOL_METRICS]
                lines.append(f"| {algo} | {ep} | " + " | ".join(cells) + " |")
    if "survival" in figs:
        lines += ["", "## f(t) at the largest budget", "", f"![f(t)]({figs['survival']})"]
    lines += ["", "## Seeds", ""] + [f"- {k}: {v}" for k, v in s["seeds"].items()]
    write_report_md(out, lines)
    return {"out": str(out), "cells": len(results),
            "answers": [f"{h['id']} ({h['protocol']}) {h['comparison']}: {h['verdict']} "
                        f"(Holm p {fmt_p(h['p_holm'])})" for h in hyp]}
