#!/usr/bin/env bash
# The generalist study's fields (run from the repository root; deterministic): the family
# (16 train fields, 8 held out whose release, current heading and eddy count lie outside the
# train ranges) and two of its held-out fields resampled as irregular point clouds, written
# as CSV files as a survey would deliver them.
set -euo pipefail
d=results/generalist
mbmarl field family --out "$d/family" --n 16 --heldout 8 --seed 22 --overwrite
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mbmarl field family --out "$tmp/clouds" --n 16 --heldout 8 --seed 22 --cloud 0.7
mkdir -p "$d/clouds"
python - "$tmp/clouds" "$d/clouds" <<'PY'
import sys
import numpy as np
from mbmarl.fields.family import load_family
_, fields = load_family(sys.argv[1], "heldout")
for i, f in enumerate(fields[:2]):
    np.savetxt(f"{sys.argv[2]}/cloud-{i}.csv", np.column_stack([f.points, f.conc]),
               delimiter=",", header="x,y,z,c", comments="", fmt="%.3f,%.3f,%.3f,%.6g")
PY
