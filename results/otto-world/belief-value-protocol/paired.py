"""The plan's tests (PLAN.md) on a finished run's ``episodes.npz``: per evaluation world, the
judged network's expected arrival time (a failure's unfound mass charged at the step limit)
against infotaxis's and space-aware infotaxis's on the same world; one-sided paired t-tests
and Wilcoxon signed-rank tests, Holm over the two t-tests. Writes ``paired.json`` beside it.
``--episodes`` and ``--judged`` name another file and searcher (evaluate.py's
``--per-episode`` file and its row names).

    .venv/bin/python results/otto-world/belief-value-protocol/paired.py \\
        --run results/otto-world/belief-value-protocol
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

from mbmarl.reporting.stats import holm
from mbmarl.support.names import BELIEF_VALUE, INFOTAXIS

LIMIT = 1283  # the world's step limit (OTTO's autoset for 2-D, lambda/dx 2, R dt 2)
JUDGED = f"{BELIEF_VALUE} (best on tuning worlds)"  # as train.py names its rows
HEURISTICS = (INFOTAXIS, f"space-aware {INFOTAXIS}")


def charged(z, name: str) -> np.ndarray:
    arr, pnf = z[f"{name}/arrival"].astype(float), z[f"{name}/p_not_found"].astype(float)
    failed, steps = z[f"{name}/failed"].astype(bool), z[f"{name}/steps"].astype(float)
    return arr + np.where(failed, pnf * np.maximum(LIMIT - steps, 0.0), 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="results/otto-world/belief-value-protocol")
    ap.add_argument("--episodes", default="episodes.npz", help="in --run")
    ap.add_argument("--judged", default=JUDGED, help="the searcher under test (its row name)")
    args = ap.parse_args()
    run, judged = Path(args.run), args.judged
    with np.load(run / args.episodes) as z:
        ours = charged(z, judged)
        rows = []
        for h in HEURISTICS:
            theirs = charged(z, h)
            d = ours - theirs
            rows.append({
                "comparison": f"{judged} vs {h}", "hypothesis": "ours lower",
                "episodes": len(d), "ours_mean": float(ours.mean()),
                "theirs_mean": float(theirs.mean()), "mean_difference": float(d.mean()),
                "ci95_difference": float(1.96 * d.std(ddof=1) / np.sqrt(len(d))),
                "ours_lower": int((d < 0).sum()), "ours_higher": int((d > 0).sum()),
                "p_t_one_sided": float(stats.ttest_rel(ours, theirs, alternative="less").pvalue),
                "p_wilcoxon_one_sided": float(stats.wilcoxon(d, alternative="less").pvalue),
            })
    for row, q in zip(rows, holm([r["p_t_one_sided"] for r in rows]), strict=True):
        row["p_holm"] = q
        row["verdict"] = ("shown" if q < 0.05 and row["mean_difference"] < 0 else "not shown")
    (run / "paired.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("| comparison | ours | theirs | difference ± 95 % | lower / higher | p (t, one-sided) "
          "| Wilcoxon p | Holm p | verdict |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['comparison']} | {r['ours_mean']:.2f} | {r['theirs_mean']:.2f} | "
              f"{r['mean_difference']:+.2f} ± {r['ci95_difference']:.2f} | {r['ours_lower']} / "
              f"{r['ours_higher']} | {r['p_t_one_sided']:.3g} | {r['p_wilcoxon_one_sided']:.3g} "
              f"| {r['p_holm']:.3g} | {r['verdict']} |")


if __name__ == "__main__":
    main()
