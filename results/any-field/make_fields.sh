#!/usr/bin/env bash
# The any-field study's fields (run from the repository root; deterministic): a new held-out
# family (family seed 88: no choice of the searcher was made on it; the generator's held-out
# rule as in the generalist study) and every test world with its concentrations x 1000 and
# x 0.001, as a user whose sensor reports other units would have it.
set -euo pipefail
d=results/any-field
mbmarl=${MBMARL:-.venv/bin/mbmarl}
"$mbmarl" field family --out "$d/family" --n 16 --heldout 8 --seed 88 --overwrite > /dev/null
rm -rf "$d/family/train"  # only the held-out split is a test world here
mkdir -p "$d/scaled"
"${PYTHON:-.venv/bin/python}" - <<'PY'
import numpy as np

from mbmarl.fields.field import Field
from mbmarl.fields.io import load_field, save_field
from mbmarl.reproduce.any_field import SCALES, WORLDS, scaled_path

for world, spec in WORLDS.items():
    fld = load_field(spec["field"])
    for tag, k in SCALES.items():
        out = Field.from_arrays(fld.points, np.asarray(fld.conc, np.float64) * k,
                                name=f"{fld.name}-{tag}", meta={"scaled_from": spec["field"],
                                                                "factor": k})
        save_field(out, scaled_path(world, tag))
PY
echo "fields: $(ls $d/family/heldout | wc -l) new held-out, $(ls $d/scaled | wc -l) scaled copies"
