"""Our side of the OTTO comparison (issue 36): infotaxis and space-aware infotaxis in OTTO's
2-D source-tracking world (lambda/dx 2, R dt 2, OTTO's autoset grid 37 x 37, 4 hit values,
step limit 1283), measured two ways, each on --episodes episodes:

- ``world``: the registered environment (``--env source-tracking``), which draws a source per
  episode; the arrival time is the step the agent lands on it (what ``mbmarl baseline
  tracking-infotaxis --env source-tracking --max-steps 1283 --trials N --seed S`` runs);
- ``protocol``: OTTO's own evaluation protocol (evaluate.py) with our searcher: no source,
  hits drawn from the belief, each episode's arrival time its expectation
  (:func:`mbmarl.algos.tracking_infotaxis.bayes_episodes`).

Mean +- 1.96 standard errors (OTTO's "+/-"), failures as OTTO counts them (the step limit or
stuck); the mean is over what was found (OTTO's pooled mean divides by the probability found).

    .venv/bin/python results/otto-world/ours.py --episodes 6400 --seed 0 \
        --out results/otto-world/ours.json
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax
import numpy as np

from mbmarl.algos import registry
from mbmarl.algos.tracking_infotaxis import bayes_episodes
from mbmarl.core.loop import phase_key
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.pipeline.searchers import run_searcher


def ci(x) -> tuple[float, float]:
    x = np.asarray(x, float)
    return float(x.mean()), float(1.96 * x.std() / math.sqrt(len(x)))


def world(env, space_aware: bool, episodes: int, seed: int) -> dict:
    t0 = time.perf_counter()
    summary, res, _ = run_searcher(registry.TRACKING_INFOTAXIS, env, seed, episodes,
                                   overrides=[f"space_aware={str(space_aware).lower()}"],
                                   log=lambda *a: None)
    steps = np.asarray(res.steps)[:, 0]
    ok = np.asarray(res.success)[:, 0]
    mean, half = ci(steps[ok])
    at_limit = ci(np.where(ok, steps, env.max_steps))
    return {"episodes": episodes, "mean": mean, "ci95": half, "failed": int((~ok).sum()),
            "mean_failures_at_limit": at_limit[0], "median": float(np.median(steps[ok])),
            "seconds": round(time.perf_counter() - t0, 1)}


def protocol(env, space_aware: bool, episodes: int, seed: int) -> dict:
    from mbmarl.algos.tracking_infotaxis import TrackingInfotaxisConfig

    t0 = time.perf_counter()
    r = jax.device_get(bayes_episodes(env, TrackingInfotaxisConfig(space_aware=space_aware),
                                      phase_key(seed, "evaluate"), episodes))
    found = 1.0 - np.asarray(r.p_not_found, float)
    mean, half = ci(r.arrival)
    return {"episodes": episodes, "mean": float(np.sum(r.weighted) / found.sum()),
            "mean_of_episode_means": mean, "ci95": half, "failed": int(np.sum(r.failed)),
            "p_not_found": float(1.0 - found.mean()), "max_steps_run": int(np.max(r.steps)),
            "seconds": round(time.perf_counter() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/otto-world/ours.json")
    args = ap.parse_args()
    env = make_env(env_spec("source-tracking", agents=1, max_steps=1283))
    assert (env.Ngrid, env.Nhits, env.stop_t) == (37, 4, 1283), "not OTTO's autoset"
    out = {"world": env.describe(), "seed": args.seed, "jax": jax.__version__}
    for name, sa in (("infotaxis", False), ("space-aware infotaxis", True)):
        out[name] = {"world": world(env, sa, args.episodes, args.seed),
                     "protocol": protocol(env, sa, args.episodes, args.seed)}
        print(name, json.dumps(out[name]), flush=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
