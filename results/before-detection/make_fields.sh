#!/usr/bin/env bash
# The before-detection study's new held-out family (run from the repository root;
# deterministic): family seed 99, which no choice of the searcher was made on; the
# generator's held-out rule as in the generalist study. Only the held-out split is a world.
set -euo pipefail
d=results/before-detection
mbmarl=${MBMARL:-.venv/bin/mbmarl}
"$mbmarl" field family --out "$d/family" --n 16 --heldout 8 --seed 99 --overwrite > /dev/null
rm -rf "$d/family/train"
echo "fields: $(ls $d/family/heldout | wc -l) held-out"
