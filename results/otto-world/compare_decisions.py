"""Decision by decision against OTTO's own code (issue 36): OTTO's ``SourceTracking`` (its
Bayesian mode, as evaluate.py runs it) and ``HeuristicPolicy`` fly --episodes episodes in
2-D (lambda/dx 2, R dt 2); at every step our searcher scores the moves on OTTO's belief (cast
to float32) and picks one. Also the hit model: OTTO's likelihood table, grid and hit count
against ours. Needs a checkout of C0PEP0D/otto (its ``otto`` package on --otto; numpy, scipy);
OTTO's random draws are made reproducible here by one seeded ``RandomState``.

    .venv/bin/python results/otto-world/compare_decisions.py --otto /tmp/otto --episodes 40 \\
        --out results/otto-world/decisions.json
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos import tracking_infotaxis as T
from mbmarl.envs.registry import env_spec, make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--otto", required=True, help="folder holding OTTO's otto/ package")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/otto-world/decisions.json")
    args = ap.parse_args()
    sys.path.insert(0, args.otto)
    from otto.classes.heuristicpolicy import HeuristicPolicy
    from otto.classes.sourcetracking import SourceTracking

    seeded = np.random.RandomState(args.seed)
    np.random.RandomState = lambda *a, **k: seeded  # OTTO draws from a fresh RandomState()

    env = make_env(env_spec("source-tracking", agents=1, max_steps=1283))
    ref = SourceTracking(Ndim=2, lambda_over_dx=2.0, R_dt=2.0)
    table, _ = env.tables
    out = {"grid": [ref.N, env.Ngrid], "Nhits": [ref.Nhits, env.Nhits],
           "mu0": [ref.mu0_Poisson, env.mu0_Poisson],
           "hit_table_max_abs_diff": float(np.abs(ref.p_Poisson[:, 1:-1, 1:-1] - table).max())}
    for name, policy, sa in (("infotaxis", 0, False), ("space-aware infotaxis", 1, True)):
        m = T.build_model(env, T.TrackingInfotaxisConfig(space_aware=sa))
        scores = jax.jit(lambda b, x, m=m: T.move_scores(m, b, x))
        choose = jax.jit(lambda b, x, m=m: T.choose(m, b, x))
        same = total = 0
        worst = 0.0
        for _ in range(args.episodes):
            e = SourceTracking(Ndim=2, lambda_over_dx=2.0, R_dt=2.0)
            pol = HeuristicPolicy(e, policy)
            p_not_found = 1.0
            for _ in range(env.max_steps):
                theirs = pol.choose_action()
                if sa:
                    _, ref_vals = pol._space_aware_infotaxis()
                else:
                    _, gain = pol._infotaxis()
                    ref_vals = e.entropy - gain  # expected entropy after each move
                b, x = jnp.asarray(e.p_source, jnp.float32), jnp.asarray(e.agent, jnp.int32)
                vals, ours = np.asarray(scores(b, x)), int(choose(b, x))
                ok = np.isfinite(ref_vals)
                rel = np.abs(vals[ok] - ref_vals[ok]) / np.maximum(np.abs(ref_vals[ok]), 1e-30)
                worst = max(worst, float(rel.max()))
                same += ours == theirs
                total += 1
                _, p_end, done = e.step(theirs)
                p_not_found *= 1 - p_end
                if p_not_found < 1e-6 or done or e.agent_stuck:
                    break
        out[name] = {"episodes": args.episodes, "decisions": total, "same_move": int(same),
                     "worst_relative_score_error": worst}
        print(name, out[name], flush=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
