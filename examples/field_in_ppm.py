"""Your own survey, in your sensor's units, searched by the model-based searchers.

A field file is a CSV of ``x,y,z,concentration`` in any units and any frame (here: parts per
million at UTM coordinates, as a survey would give them). This script writes one from the
built-in generator, scaled to ppm and shifted to UTM, then runs a searcher on it; give
``--field`` to use your own file instead.

    python examples/field_in_ppm.py --searcher infotaxis --agents 4 --trials 10

What it shows: the searcher takes the readings as they are (``infotaxis`` integrates the
release out, so no maximum, unit or origin is assumed; docs/worlds.md). A known detection
threshold is given in the same units: ``--threshold 0.5`` (ppm).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.fields import Field, default_field, save_field
from mbmarl.pipeline.searchers import run_searcher

UTM = np.array([500_000.0, 4_100_000.0, 0.0])  # metres east and north of the zone's origin
PPM = 250.0  # the generated field's peak, in ppm


def survey_csv(folder: Path) -> Path:
    """The built-in plume as a survey would report it: ppm at UTM coordinates."""
    fld = default_field()
    ppm = Field.from_arrays(fld.points + UTM, fld.conc / fld.conc.max() * PPM, name="survey")
    return save_field(ppm, folder / "survey_ppm.csv")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", help="your CSV/NPZ/NetCDF field (default: a generated survey)")
    ap.add_argument("--searcher", default=INFOTAXIS, choices=[INFOTAXIS, GRADIENT])
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--max-steps", type=int, default=1000)
    ap.add_argument("--threshold", type=float, help="the sensor's detection threshold (ppm)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.field or str(survey_csv(Path(tmp)))
        env = make_env(env_spec("plume", path, args.agents, args.max_steps))
        # a threshold is infotaxis's knob (gradient ascent reads no units)
        given = args.threshold and args.searcher == INFOTAXIS
        overrides = [f"threshold={args.threshold}"] if given else []
        summary, _, _ = run_searcher(args.searcher, env, seed=0, trials=args.trials,
                                     overrides=overrides)
    print(f"{args.searcher} on {Path(path).name}: found by some agent in "
          f"{summary['successes']}/{summary['trials']} trials, per agent "
          f"{summary['agent_success_rate']:.2f}")
    return summary


if __name__ == "__main__":
    main()
