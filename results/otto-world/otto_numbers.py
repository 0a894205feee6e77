"""OTTO's side of the comparison, read from what its ``evaluate.py`` wrote: the per-episode
monitoring lines (``outputs/RUN/RUN_monitoring_episodes.txt`` of a finished run, or the
``tmp/RUN/monitoring_episode_*.txt`` files of one stopped early: episodes run one after
another with N_PARALLEL = 1, so the first k are the finished ones) and, when finished, its
printed statistics. Mean +- 1.96 standard errors as evaluate.py prints them.

    .venv/bin/python results/otto-world/otto_numbers.py /tmp/otto/otto/evaluate cmp2d_p0 ...
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np


def numbers(root: Path, run: str) -> dict:
    done = root / "outputs" / run / f"{run}_monitoring_episodes.txt"
    if done.is_file():
        rows = np.loadtxt(done, ndmin=2)
    else:
        files = sorted((root / "tmp" / run).glob("monitoring_episode_*.txt"),
                       key=lambda p: int(p.stem.rsplit("_", 1)[1]))
        rows = np.array([np.loadtxt(f) for f in files], ndmin=2)
    episode, hit0, stop, _, p_not_found, mean_t = rows[:, :6].T
    n = len(mean_t)
    out = {"run": run, "finished": done.is_file(), "episodes": n,
           "mean": float(mean_t.mean()), "ci95": float(1.96 * mean_t.std() / math.sqrt(n)),
           "failed": int((stop != 1).sum()), "p_not_found_max": float(p_not_found.max()),
           "initial_hit_fractions": {int(h): float((hit0 == h).mean()) for h in np.unique(hit0)},
           "episodes_contiguous": bool(np.array_equal(np.sort(episode), np.arange(n)))}
    stats = root / "outputs" / run / f"{run}_statistics.txt"
    if stats.is_file():  # evaluate.py's own pooled numbers
        vals = dict(line.split() for line in stats.read_text().splitlines() if line.strip())
        out["evaluate_py"] = {k: float(vals[k]) for k in ("mean_t", "p50_t", "p_not_found")}
    return out


if __name__ == "__main__":
    root = Path(sys.argv[1])
    print(json.dumps({run: numbers(root, run) for run in sys.argv[2:]}, indent=1))
