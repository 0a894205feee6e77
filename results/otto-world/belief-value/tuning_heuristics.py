"""Infotaxis and space-aware infotaxis on the tuning worlds of train.py (the 504 OTTO-protocol
episodes of train()'s evaluations, in its batches of 8): the yardstick of curves.json.

    nice -n 5 .venv/bin/python results/otto-world/belief-value/tuning_heuristics.py
"""
import json
import time

import jax

from mbmarl.algos import belief_value as BV
from mbmarl.algos import registry
from mbmarl.algos.registry import INFOTAXIS
from mbmarl.algos.tracking_infotaxis import TrackingInfotaxisConfig, bayes_episodes
from mbmarl.core.loop import phase_key
from mbmarl.envs.registry import env_spec, make_env

env = make_env(env_spec("source-tracking", agents=1, max_steps=1283))
key = jax.random.fold_in(phase_key(0, "online", registry.BELIEF_VALUE), 1)
out = {}
for name, sa in ((INFOTAXIS, False), (f"space-aware {INFOTAXIS}", True)):
    t = time.time()
    r = bayes_episodes(env, TrackingInfotaxisConfig(space_aware=sa), key, 504, batch=8)
    out[name] = {**BV.protocol_summary(r, env.max_steps), "seconds": round(time.time() - t, 1)}
    print(name, out[name], flush=True)
json.dump(out, open("results/otto-world/belief-value/tuning_worlds_heuristics.json", "w"), indent=1)
