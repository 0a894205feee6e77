"""The kit every study's report is made with: a protocol's row of a result, a per-seed
statistic, time to the source with failures counted, f(t) and its figure, the walk over a
plan's cells, the formats of means, CIs and p-values, and the paired test by seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbmarl.algos.registry import GRADIENT
from mbmarl.core.metrics import mean_ci
from mbmarl.reporting import stats
from mbmarl.settings.defaults import MAX_STEPS

# the planned studies' tables (budget, generalist): these columns under both protocols
PROTOCOL_METRICS = (("agent_success_rate", "per agent"), ("success_rate", "any agent"),
                    ("first_censored_steps", "steps (failures at limit)"))
PROTOCOLS = (("greedy", False), ("epsilon", True))
GRADIENT_ASCENT = f"{GRADIENT} ascent"  # how the field studies' tables name it
STEPS_VS_GRADIENT_EPS = f"steps-vs-{GRADIENT}-eps"  # their hypothesis against it, with epsilon


def protocol_row(row: dict, explore: bool) -> dict:
    """An evaluation's greedy numbers, or its epsilon ones (empty where none were run)."""
    return (row.get("explore") or {}) if explore else row


def seed_stat(values) -> dict:
    v = np.array([np.nan if x is None else x for x in values], float)
    ok = v[~np.isnan(v)]
    if not len(ok):
        return {"mean": None, "ci95": None, "n": 0, "per_seed": [None] * len(v)}
    m, h = mean_ci(ok)
    return {"mean": float(m), "ci95": float(h) if len(ok) >= 2 else None, "n": int(len(ok)),
            "per_seed": [None if np.isnan(x) else float(x) for x in v]}


def with_censored(g: dict, limit: int) -> dict:
    """``g`` with ``first_censored_steps`` (trials without a success counted at the step
    limit), derived from its counts where a cell made before that number existed lacks it."""
    if g.get("first_censored_steps") is not None or not g.get("trials"):
        return g
    k, n = g.get("successes"), g["trials"]
    if k is None:
        return g
    found = (g.get("mean_steps") or 0.0) * k
    return {**g, "first_censored_steps": (found + limit * (n - k)) / n}


def survival_stats(got) -> dict | None:
    """Mean and 95 % CI over seeds of f(t) (greedy), where every seed's result has it (cells
    made before f(t) existed do not)."""
    curves = [g.get("survival") for g in got]
    if not curves or not all(curves):
        return None
    m, h = mean_ci(np.array(curves, float), axis=0)
    return {"mean": [float(x) for x in m], "ci95": [float(x) for x in h]}


def survival_lines(ax, curves, limit: int, alpha: float = 0.15) -> None:
    """``(label, f(t))`` pairs on ``ax``: each mean over steps 0..limit with its 95 % band."""
    for label, f in curves:
        m, h = np.array(f["mean"]), np.array(f["ci95"])
        t = np.linspace(0, limit, len(m))
        ax.plot(t, m, label=label)
        ax.fill_between(t, m - h, m + h, alpha=alpha)
    ax.set_xlabel("step t")


def plot_survival(table: dict, limit: int, path, title: str):
    """f(t) of every controller of every condition that has it; ``None`` if none has."""
    rows = [(f"{a} ({cond})" if len(table) > 1 else a, st["survival"])
            for cond, row in table.items() for a, st in row["algorithms"].items()
            if st.get("survival")]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    survival_lines(ax, rows, limit)
    ax.set_ylabel("f(t): agents not yet at the source (greedy)")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def explore_stats(got, metrics) -> dict | None:
    """The stats of the protocol's epsilon evaluation (``result["explore"]``) where every
    seed has one; its ``epsilon`` beside them."""
    if not got or not all(g.get("explore") for g in got):
        return None
    st = {m: seed_stat([g["explore"].get(m) for g in got]) for m in metrics}
    return {**st, "epsilon": got[0]["explore"]["epsilon"]}


def mean_curve(curves) -> dict:
    """Mean and 95 % CI over seeds of curves cut to the shortest."""
    if not curves:
        return {}
    width = min(len(c) for c in curves)
    m, h = mean_ci(np.array([c[:width] for c in curves], float), axis=0)
    return {"mean": [float(x) for x in m], "ci95": [float(x) for x in h]}


def tables(experiments: dict, results: dict, algo_stats, more) -> dict:
    """``{exp: {cond: {"seeds", "algorithms": {algo: algo_stats(its per-seed results)},
    **more(the condition's cell results)}}}``: the walk every report's summary makes."""
    out = {}
    for exp, conds in experiments.items():
        table = {}
        for cond, cells in conds.items():
            rs = [results[c.key] for c in cells]
            limit = int(cells[0].config.get("max_steps", MAX_STEPS))

            def got(a, rs=rs, limit=limit):
                out = []
                for r in rs:
                    g = with_censored(r["algorithms"][a], limit)
                    if g.get("explore"):
                        g = {**g, "explore": with_censored(g["explore"], limit)}
                    out.append(g)
                return out

            algos = {a: algo_stats(got(a)) for a in rs[0]["algorithms"]}
            table[cond] = {"seeds": [c.seed for c in cells], "algorithms": algos, **more(rs)}
        out[exp] = table
    return out


def _fmt_mean_ci(st, mean: str, ci: str, n: str) -> str:
    if not st or st.get("mean") is None:
        return "-"
    if st.get("ci95") is None:  # one seed: no CI
        return f"{st['mean']:{mean}} (n{n}{st['n']})"
    return f"{st['mean']:{mean}} ± {st['ci95']:{ci}} (n{n}{st['n']})"


def fmt_ci(st) -> str:
    """``mean ± CI (n N)`` to three decimals (the studies' tables of success rates)."""
    return _fmt_mean_ci(st, ".3f", ".3f", " ")


def fmt_p(x) -> str:
    return "-" if x is None else f"{x:.2g}"


def comparison_cells(h: dict) -> str:
    """A comparison's table cells: ``A | B | wins/losses | p | Wilcoxon p | Holm p`` (a trend
    has no wins)."""
    mean = lambda v: "-" if v is None else f"{v:.3g}"  # noqa: E731
    wl = f"{h['wins']}/{h['losses']}" if "wins" in h else "-"
    return (f"{mean(h['a_mean'])} | {mean(h['b_mean'])} | {wl} | {fmt_p(h['p'])} | "
            f"{fmt_p(h.get('p_wilcoxon'))} | {fmt_p(h['p_holm'])}")


def step_limit(experiments: dict) -> int:
    """The episodes' step limit, from the first cell of the plan."""
    first = next(iter(next(iter(experiments.values())).values()))[0]
    return int(first.config.get("max_steps", MAX_STEPS))


def pair_by_seed(a: dict, b: dict, what: str) -> dict:
    """The paired test over the seeds both ``{seed: value}`` sides have (a report on finished
    cells only may have more seeds on one side)."""
    seeds = sorted(set(a) & set(b))
    return {**stats.paired([a[k] for k in seeds], [b[k] for k in seeds], what), "seeds": seeds}


def fmt_stat(st) -> str:
    """``mean ± CI (n=N)`` to three significant digits (the paper reproduction's tables)."""
    return _fmt_mean_ci(st, ".3g", ".2g", "=")


def write_report_md(out, lines) -> None:
    """``out/report.md`` from ``lines``, through a new unique temporary file (never a fixed
    name a link could stand at), moved into place when whole."""
    from mbmarl.artifacts.folders import atomic_file

    with atomic_file(Path(out) / "report.md", overwrite=True) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def target_lines(targets: list[dict]) -> list[str]:
    """The rows of a targets table (``world | protocol | per agent | any agent | met``)."""
    yn = {True: "yes", False: "no", None: "-"}
    f = (lambda v: "-" if v is None else f"{v:.3f}")  # noqa: E731
    return [f"| {t['world']} | {t['protocol']} | {f(t['agent'])} | {f(t['any'])} | "
            f"{yn[t['met']]} |" for t in targets]


def world_lines(worlds: dict, controllers, label=str) -> list[str]:
    """The table of every controller in every world, each protocol's metrics as mean ± 95 %
    CI over seeds (``worlds``: ``{controller: {world: {protocol: {metric: seed stat}}}}``;
    ``label``: how a world is named)."""
    cols = [f"{name}, {p}" for p, _ in PROTOCOLS for _, name in PROTOCOL_METRICS]
    lines = ["| controller | world | " + " | ".join(cols) + " |",
             "| --- | --- | " + "--- | " * len(cols)]
    for c in controllers:
        for w, by in worlds[c].items():
            cells = [fmt_ci(by[p][m]) for p, _ in PROTOCOLS for m, _ in PROTOCOL_METRICS]
            lines.append(f"| {c} | {label(w)} | " + " | ".join(cells) + " |")
    return lines


def target_rows(by_world: dict, worlds, agent: float = 0.95, any_agent: float = 0.99) -> list:
    """Per world of ``worlds`` and protocol, one controller's mean per-agent and any-agent
    success (``by_world``: ``{world: {protocol: {metric: seed stat}}}``) and whether both
    reach their targets (``None`` where a world has no seed yet)."""
    out = []
    for w in worlds:
        by = by_world.get(w)
        for proto, _ in PROTOCOLS:
            a = by[proto]["agent_success_rate"]["mean"] if by else None
            y = by[proto]["success_rate"]["mean"] if by else None
            out.append({"world": w, "protocol": proto, "agent": a, "any": y,
                        "met": None if a is None or y is None
                        else bool(a >= agent and y >= any_agent)})
    return out
