"""The side-by-side table: OTTO's runs (otto.json, from otto_numbers.py) and ours (ours.json,
from ours.py), each mean +- 1.96 SE, whether ours lies inside OTTO's interval, and the gap in
standard errors of the difference (Welch's z). OTTO's two infotaxis runs are pooled too.

    .venv/bin/python results/otto-world/summary.py   # writes results/otto-world/results.json
"""

from __future__ import annotations

import json
import math
from pathlib import Path

HERE = Path(__file__).parent


def se(r) -> float:
    return r["ci95"] / 1.96


def pooled(runs: list[dict]) -> dict:
    n = sum(r["episodes"] for r in runs)
    mean = sum(r["episodes"] * r["mean"] for r in runs) / n
    # per-episode second moments back from each run's mean and (ddof 0) standard deviation
    m2 = sum(r["episodes"] * ((se(r) * math.sqrt(r["episodes"])) ** 2 + r["mean"] ** 2)
             for r in runs) / n
    return {"episodes": n, "mean": mean, "ci95": 1.96 * math.sqrt(m2 - mean**2) / math.sqrt(n),
            "failed": sum(r["failed"] for r in runs)}


def main() -> None:
    otto = json.loads((HERE / "otto.json").read_text())
    ours = json.loads((HERE / "ours.json").read_text())
    refs = {"infotaxis": {"OTTO run 1": otto["cmp2d_p0"], "OTTO run 2": otto["cmp2d_p0_b"]},
            "space-aware infotaxis": {"OTTO": otto["cmp2d_p1"]}}
    refs["infotaxis"]["OTTO runs 1+2"] = pooled([otto["cmp2d_p0"], otto["cmp2d_p0_b"]])
    out, rows = {}, []
    for policy, theirs in refs.items():
        out[policy] = {"otto": theirs, "ours": ours[policy], "vs": {}}
        for name, r in theirs.items():
            rows.append(f"| {policy} | {name} (evaluate.py) | {r['episodes']} | "
                        f"{r['mean']:.2f} ± {r['ci95']:.2f} | {r['failed']} | |")
        for how in ("world", "protocol"):
            mine = ours[policy][how]
            cmp = {}
            for name, r in theirs.items():
                z = (mine["mean"] - r["mean"]) / math.hypot(se(mine), se(r))
                inside = abs(mine["mean"] - r["mean"]) <= r["ci95"]
                cmp[name] = {"inside_otto_ci": inside, "z": round(z, 2)}
            out[policy]["vs"][how] = cmp
            verdict = "; ".join(f"{'inside' if c['inside_otto_ci'] else 'outside'} {n} "
                                f"(z {c['z']:+.2f})" for n, c in cmp.items())
            label = "ours, the world (source drawn)" if how == "world" else \
                "ours, OTTO's protocol"
            rows.append(f"| {policy} | {label} | {mine['episodes']} | {mine['mean']:.2f} ± "
                        f"{mine['ci95']:.2f} | {mine['failed']} | {verdict} |")
    (HERE / "results.json").write_text(json.dumps(out, indent=1) + "\n")
    print("| policy | who | episodes | mean arrival ± 95 % | failed | ours against OTTO's CI |")
    print("| --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
