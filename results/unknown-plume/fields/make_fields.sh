#!/usr/bin/env bash
# Two held-out generated fields for the unknown-plume study (run from the repository root;
# deterministic). No choice of the searcher was made on them.
set -euo pipefail
d=results/unknown-plume/fields
# D: a slower current the other way, the source mid-depth
mbmarl field generate --out "$d/plume-d.npz" --overwrite --seed 11 --source 75 35 8 \
  --current 0.07 --current-heading 2.6 --n-eddies 5
# E: a faster current across the box, more turbulence
mbmarl field generate --out "$d/plume-e.npz" --overwrite --seed 12 --source 45 85 3 \
  --current 0.2 --current-heading -1.3 --n-eddies 8 --turbulence 0.2
