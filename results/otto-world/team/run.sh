#!/usr/bin/env bash
# exploratory: 4 agents in OTTO's default 2-D world, team over the lossy link, 32 trials, seed 0
cd /tmp/otto-team-wt; export PYTHONPATH=/tmp/otto-team-wt/src
for p in 1.0 0.8 0.5 0.0; do
  for a in "tracking-infotaxis" "tracking-infotaxis --set space_aware=true" "belief-value --set model=/work/main/results/otto-world/belief-value/model_final.npz"; do
    tag=$(echo "$a" | cut -d' ' -f1)$(echo "$a" | grep -q space_aware && echo -sa)
    nice -n 5 /work/main/.venv/bin/mbmarl baseline $a --env source-tracking --max-steps 1283 --agents 4 --comm-loss $p --trials 32 --seed 0 --json > /work/otto-team/$tag-p$p.json 2>/work/otto-team/$tag-p$p.err
  done
done
