"""The cells of PLAN.md (team-lossy's runner, results/otto-world/team-lossy/run.py, on seed
711 with this plan's three searchers); each cell is written to cells/ when it finishes.

    .venv/bin/python results/otto-world/team-found/run.py
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "team-lossy"))

import run as lossy  # noqa: E402  (team-lossy's run.py)

SEED = 711
BV_F = "belief-value, space-aware before a hit and once found"
BV_H = "belief-value, space-aware before a hit"
SA = "space-aware infotaxis"
SEARCHERS = (BV_F, BV_H, SA)

if __name__ == "__main__":
    lossy.main(SEED, SEARCHERS, HERE)
