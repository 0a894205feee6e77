#!/usr/bin/env bash
# The science study's other fields (run from the repository root; deterministic).
set -euo pipefail
d=results/science/fields
# B: the default generator, another seed and other knobs (source, current, heading, eddies)
mbmarl field generate --out "$d/plume-b.npz" --overwrite --seed 3 --source 20 60 4 \
  --current 0.16 --current-heading 0.35 --n-eddies 9 --eddy-circulation 8
# C: a user's survey: an irregular, offset point cloud written as a CSV (UTM-like metres), from
# a third generated plume sampled at jittered random places, as a sensor log would be (x, y: UTM
# easting and northing, z: depth)
python - "$d" <<'PY'
import sys
import numpy as np
from mbmarl.fields import PlumeConfig, generate_plume
d = sys.argv[1]
f = generate_plume(PlumeConfig(seed=7, source=(14.0, 40.0, 3.0), current=0.09,
                               current_heading=-0.2, n_eddies=4))
rng = np.random.default_rng(7)
keep = rng.random(len(f.points)) < 0.55  # a survey does not cover every grid point
pts = f.points[keep] + rng.uniform(-0.6, 0.6, (keep.sum(), 3)) * [1, 1, 0.3]
pts = np.clip(pts, 0, None) + np.array([512300.0, 4403100.0, -35.0])
np.savetxt(f"{d}/survey-c.csv", np.column_stack([pts, f.conc[keep]]), delimiter=",",
           header="x,y,z,c", comments="", fmt="%.3f,%.3f,%.3f,%.6g")
PY
