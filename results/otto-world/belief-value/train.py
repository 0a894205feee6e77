"""Train the belief-value searcher (issue 36) in OTTO's 2-D source-tracking world (lambda/dx 2,
R dt 2, OTTO's autoset grid 37 x 37, 4 hit values, step limit 1283) and judge it beside our
infotaxis and space-aware infotaxis under OTTO's evaluation protocol, on the same worlds.

Writes into --out (made if missing): ``run.json`` (the command, config, world, machine load and
times), ``curves.json`` (the value loss per iteration and the mean arrival time on the fixed
tuning worlds every --eval-every iterations; rewritten after every evaluation),
``model.npz`` (the network best on the tuning worlds), ``model_final.npz`` (the last),
``results.json`` (the final evaluation: --final-episodes episodes of OTTO's protocol from the
evaluation stream of --seed, the same keys for every searcher) and ``episodes.npz`` (each
searcher's per-episode arrival, P(not found) at the end, failure and steps, for paired tests).

    nice -n 5 .venv/bin/python results/otto-world/belief-value/train.py \\
        --out results/otto-world/belief-value --budget-min 100
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
import time
from pathlib import Path

import jax
import numpy as np

from mbmarl.algos import belief_value as BV
from mbmarl.algos import belief_value_train as BVT
from mbmarl.algos.belief_value_config import BeliefValueConfig
from mbmarl.algos.registry import BELIEF_VALUE, INFOTAXIS
from mbmarl.algos.tracking_infotaxis import TrackingInfotaxisConfig, bayes_episodes
from mbmarl.core.loop import phase_key
from mbmarl.envs.registry import env_spec, make_env


def _write_json(path: Path, data) -> None:
    tmp = path.with_suffix(".json.part")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/otto-world/belief-value")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-min", type=float, default=100.0,
                    help="stop training after the first evaluation past this many minutes")
    ap.add_argument("--final-episodes", type=int, default=4000)
    ap.add_argument("--final-batch", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a field of the belief-value config (JSON value), e.g. hidden=[512,512]")
    args = ap.parse_args()
    fields = {f.name for f in dataclasses.fields(BeliefValueConfig)}
    over = {}
    for text in args.set:
        k, v = text.split("=", 1)
        if k not in fields:
            sys.exit(f"unknown field {k!r} (fields: {', '.join(sorted(fields))})")
        val = json.loads(v)
        over[k] = tuple(val) if isinstance(val, list) else val
    cfg = dataclasses.replace(BeliefValueConfig(iterations=1_000_000, eval_every=500,
                                                eval_episodes=500), **over)
    cfg.validate()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(env_spec("source-tracking", agents=1, max_steps=1283))
    assert (env.Ngrid, env.Nhits, env.stop_t) == (37, 4, 1283), "not OTTO's autoset"

    t0 = time.time()
    run = {"command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]),
           "config": dataclasses.asdict(cfg), "seed": args.seed, "world": env.describe(),
           "jax": jax.__version__, "cpus": os.cpu_count(), "nice": os.nice(0),
           "started": time.strftime("%Y-%m-%d %H:%M:%S"), "load_at_start": os.getloadavg(),
           "loads": []}
    _write_json(out / "run.json", run)

    def on_eval(history, params, best):
        run["loads"].append({"elapsed_s": round(time.time() - t0), "load": os.getloadavg()})
        _write_json(out / "run.json", run)
        _write_json(out / "curves.json", history)
        BV.save_model(out / "model.npz", best, env)
        BV.save_model(out / "model_last.npz", params, env)

    final, best, history = BVT.train(env, cfg, args.seed, log=lambda s: print(s, flush=True),
                                    on_eval=on_eval, budget_s=60 * args.budget_min)
    train_s = time.time() - t0
    BV.save_model(out / "model.npz", best, env)
    BV.save_model(out / "model_final.npz", final, env)
    _write_json(out / "curves.json", history)

    key, n = phase_key(args.seed, "evaluate"), args.final_episodes
    results = {"protocol": "OTTO's evaluate.py (hits from the belief; expected arrival time)",
               "episodes": n, "seed": args.seed, "key": "phase_key(seed, 'evaluate')"}
    per_episode = {}

    def keep(name, r):
        per_episode.update(BV.episode_arrays(name, r))
        np.savez(out / "episodes.npz", **per_episode)

    for name, params in ((f"{BELIEF_VALUE} (best on tuning worlds)", best),
                         (f"{BELIEF_VALUE} (final)", final)):
        te = time.time()
        r = BV.value_episodes(env, params, key, n, batch=args.final_batch)
        keep(name, r)
        results[name] = {**BV.protocol_summary(r, env.max_steps),
                         "seconds": round(time.time() - te, 1)}
        print(name, json.dumps(results[name]), flush=True)
    for name, sa in ((INFOTAXIS, False), (f"space-aware {INFOTAXIS}", True)):
        te = time.time()
        r = bayes_episodes(env, TrackingInfotaxisConfig(space_aware=sa), key, n)
        keep(name, r)
        results[name] = {**BV.protocol_summary(r, env.max_steps),
                         "seconds": round(time.time() - te, 1)}
        print(name, json.dumps(results[name]), flush=True)
    run.update({"train_seconds": round(train_s, 1), "total_seconds": round(time.time() - t0, 1),
                "iterations_done": history["iterations"][-1] if history["iterations"] else 0,
                "load_at_end": os.getloadavg(), "finished": time.strftime("%Y-%m-%d %H:%M:%S")})
    _write_json(out / "run.json", run)
    _write_json(out / "results.json", results)


if __name__ == "__main__":
    main()
