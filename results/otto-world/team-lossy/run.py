"""The cells of PLAN.md: 4 agents in OTTO's 2-D world, each searcher at each link loss on the
500 worlds of seed 710; each cell's per-world arrays go to cells/<searcher>-p<p>.npz when it
finishes (a finished cell is not run again).

    .venv/bin/python results/otto-world/team-lossy/run.py
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from mbmarl.algos import belief_value as BV
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.core.loop import phase_key
from mbmarl.core.rollout import run_trials
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.support.names import BELIEF_VALUE, INFOTAXIS

HERE = Path(__file__).resolve().parent
MODEL = HERE.parent / "belief-value-protocol" / "model_final.npz"
SEED, WORLDS, AGENTS, LIMIT = 710, 500, 4, 1283
LOSSES = (0.0, 0.5, 0.8)
BV_H = f"{BELIEF_VALUE}, space-aware before a hit"
BV_F = f"{BV_H} and once found"
SA = f"space-aware {INFOTAXIS}"
# each searcher's name in the tables: belief-value's (before_hit, after_found), or infotaxis's
# space_aware
SETTINGS = {BELIEF_VALUE: ("value", "value"), BV_H: ("space-aware", "value"),
            BV_F: ("space-aware", "space-aware"), INFOTAXIS: False, SA: True}
SEARCHERS = (BELIEF_VALUE, BV_H, INFOTAXIS, SA)
STUDIES = {"team-lossy": (SEED, SEARCHERS), "team-found": (711, (BV_F, BV_H, SA))}


def controller(name, env, p):
    setting = SETTINGS[name]
    if isinstance(setting, tuple):
        before, after = setting
        return BV.value_controller(BV.load_model(str(MODEL), env), env, p=p, before_hit=before,
                                   after_found=after)
    cfg = T.TrackingInfotaxisConfig(space_aware=setting)
    return T.tracking_controller(T.build_model(env, cfg), p)


def cell_path(name, p, here: Path = HERE) -> Path:
    return here / "cells" / f"{name.replace(', ', '_').replace(' ', '-')}-p{p}.npz"


def main(seed: int = SEED, searchers=SEARCHERS, here: Path = HERE) -> None:
    """Every cell of ``searchers`` at every loss on the worlds of ``seed``, into ``here``."""
    env = make_env(env_spec("source-tracking", agents=AGENTS, max_steps=LIMIT))
    (here / "cells").mkdir(exist_ok=True)
    for p in LOSSES:
        for name in searchers:
            out = cell_path(name, p, here)
            if out.exists():
                continue
            t = time.time()
            r = run_trials(env, env.default_params(), controller(name, env, p),
                           phase_key(seed, "evaluate"), WORLDS, LIMIT, False, True)
            r = jax.device_get(r)
            part = out.with_suffix(".part.npz")
            np.savez(part, success=np.asarray(r.success), steps=np.asarray(r.steps))
            os.replace(part, out)
            took = time.time() - t
            print(json.dumps({"cell": out.name, "seconds": round(took, 1),
                              "agent_success": float(np.mean(r.success)),
                              "load": os.getloadavg()[0]}), flush=True)
    print("all cells done", file=sys.stderr)


if __name__ == "__main__":
    main()
