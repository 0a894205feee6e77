#!/usr/bin/env bash
# Exploratory (docs/otto-world.md, "Several agents"): 4 agents in OTTO's default 2-D world over
# the lossy link, 32 trials, seed 0; made at 2e15451. Run from anywhere in a checkout.
set -euo pipefail
cd "$(dirname "$0")/../../.."
out=results/otto-world/team
for p in 1.0 0.8 0.5 0.0; do
  for a in "tracking-infotaxis" "tracking-infotaxis --set space_aware=true" \
           "belief-value --set model=results/otto-world/belief-value/model_final.npz"; do
    tag=$(echo "$a" | cut -d' ' -f1)$(echo "$a" | grep -q space_aware && echo -sa || true)
    # shellcheck disable=SC2086
    .venv/bin/mbmarl baseline $a --env source-tracking --max-steps 1283 --agents 4 \
        --comm-loss $p --trials 32 --seed 0 --json > "$out/$tag-p$p.json"
  done
done
