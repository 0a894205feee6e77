"""A saved belief-value network (train.py's model.npz) under OTTO's evaluation protocol in the
2-D world of train.py, on the tuning worlds of training (``--worlds tune``) or the evaluation
stream (``--worlds evaluate``, the keys of train.py's results.json), optionally with the value
averaged over the grid's 8 symmetries (``--average``, OTTO's SYM_EVAL_ENSEMBLE_AVG), optionally
beside infotaxis and space-aware infotaxis on the same keys (``--heuristics``); with
``--per-episode F.npz`` each searcher's per-world arrival, P(not found), failure and steps
(train.py's ``episodes.npz`` keys, for paired tests).

    .venv/bin/python results/otto-world/belief-value/evaluate.py --model \\
        results/otto-world/belief-value/model.npz --worlds tune --episodes 500 --average
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

from mbmarl.algos import belief_value as BV
from mbmarl.algos import registry
from mbmarl.algos.tracking_infotaxis import TrackingInfotaxisConfig, bayes_episodes
from mbmarl.core.loop import phase_key
from mbmarl.envs.registry import env_spec, make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--worlds", choices=("tune", "evaluate"), default="tune")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--average", action="store_true")
    ap.add_argument("--heuristics", action="store_true")
    ap.add_argument("--out", default=None, help="write the numbers here (JSON)")
    ap.add_argument("--per-episode", default=None, help="write per-world numbers here (npz)")
    args = ap.parse_args()
    env = make_env(env_spec("source-tracking", agents=1, max_steps=1283))
    params = BV.load_model(args.model, env)
    if args.worlds == "tune":  # train()'s default tuning worlds
        key = jax.random.fold_in(phase_key(args.seed, "online", registry.BELIEF_VALUE), 1)
    else:
        key = phase_key(args.seed, "evaluate")
    out = {"model": args.model, "worlds": args.worlds, "episodes": args.episodes,
           "seed": args.seed, "load_at_start": os.getloadavg()}
    t = time.time()
    batch = 8 if args.worlds == "tune" else 1  # tune: train()'s batches, so train()'s worlds
    per_episode = {}

    def keep(name, r):  # written after each searcher, so a cut run keeps what finished
        per_episode.update(BV.episode_arrays(name, r))
        if args.per_episode:
            np.savez(args.per_episode, **per_episode)

    r = BV.value_episodes(env, params, key, args.episodes, batch=batch, average=args.average)
    name = registry.BELIEF_VALUE + (" (symmetry-averaged)" if args.average else "")
    keep(name, r)
    out[name] = {**BV.protocol_summary(r, env.max_steps), "seconds": round(time.time() - t, 1)}
    print(name, json.dumps(out[name]), flush=True)
    if args.heuristics:
        for label, sa in ((registry.INFOTAXIS, False), (f"space-aware {registry.INFOTAXIS}", True)):
            t = time.time()
            r = bayes_episodes(env, TrackingInfotaxisConfig(space_aware=sa), key, args.episodes,
                               batch=batch)
            keep(label, r)
            out[label] = {**BV.protocol_summary(r, env.max_steps),
                          "seconds": round(time.time() - t, 1)}
            print(label, json.dumps(out[label]), flush=True)
    out["load_at_end"] = os.getloadavg()
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
