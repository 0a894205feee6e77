"""Calibration of the default field: stats and gradient-ascent success for knob variations.

Usage: python benchmarks/calibrate_field.py knob=value [knob=value ...] [seeds=0,1,2]
Prints one line per seed: near-zero fraction, local maxima, gradient successes / 100, mean steps.
"""

import sys
import time

import jax

from mbmarl.algos.gradient import gradient_ascent
from mbmarl.core.rollout import run_trials, summarize
from mbmarl.envs import PlumeEnv
from mbmarl.fields.stats import field_stats
from mbmarl.fields.synth import PlumeConfig, generate_plume


def parse(argv):
    kw, seeds = {}, [0]
    for arg in argv:
        k, v = arg.split("=")
        if k == "seeds":
            seeds = [int(x) for x in v.split(",")]
            continue
        default = getattr(PlumeConfig(), k)
        kw[k] = (
            tuple(float(x) for x in v.split(","))
            if isinstance(default, tuple)
            else type(default)(v)
        )
    return kw, seeds


def main(argv):
    kw, seeds = parse(argv)
    for seed in seeds:
        t0 = time.perf_counter()
        fld = generate_plume(PlumeConfig(**{**kw, "seed": seed}))
        st = field_stats(fld)
        env = PlumeEnv(fld, 1)
        res = summarize(
            run_trials(
                env,
                env.default_params(),
                gradient_ascent(env.num_actions),
                jax.random.PRNGKey(0),
                100,
                env.max_steps,
            )
        )
        release = PlumeConfig(**kw).source
        print(
            f"seed={seed} zero={st['near_zero_fraction']:.3f} maxima={st['local_maxima']} "
            f"source_ok={st['source'] == list(release)} success={res['successes']} "
            f"steps={res['mean_steps']} ({time.perf_counter() - t0:.1f}s)",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
