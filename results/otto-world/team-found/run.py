"""The cells of PLAN.md: team-lossy's runner (results/otto-world/team-lossy/run.py) on this
plan's seed and searchers (its ``STUDIES``); each cell is written to cells/ when it finishes.

    .venv/bin/python results/otto-world/team-found/run.py
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "team-lossy"))

import run as lossy  # noqa: E402  (team-lossy's run.py)

if __name__ == "__main__":
    lossy.main(*lossy.STUDIES["team-found"], HERE)
