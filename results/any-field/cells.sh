#!/usr/bin/env bash
# The study's cells, run or gone on with, from a worktree of the plan's commit (13d2eea), seed
# by seed (every experiment of seed 500, then 501, ...) as one background process:
# `bash results/any-field/cells.sh start [first seed]`.
# `bash results/any-field/cells.sh collect` copies the finished cells into results/any-field/cells
# (a cell is written whole the moment it finishes; the runs skip the cells already there).
# OUT (default: a folder any-field-run beside the checkout) holds the run's folder and log.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
plan=${PLAN:-13d2eea}
wt=${WORKTREE:-/tmp/mbmarl-any-field-$plan}
out=${OUT:-$root/../any-field-run}
cells=$root/results/any-field/cells
case "${1:-}" in
start)
    [ -d "$wt/src" ] || git -C "$root" worktree add -f "$wt" "$plan" --detach
    if [ -f "$root/results/any-field/reproduce.json" ]; then  # cells made earlier
        mkdir -p "$out/cells"
        cp -n "$root/results/any-field/reproduce.json" "$out/"
        cp -n "$cells"/*.json "$out/cells/" 2>/dev/null || true
    fi
    first=${2:-500}
    run="cd '$wt' && for seed in \$(seq $first 509); do for only in searchers scaled oracle today; do \
PYTHONPATH='$wt/src' '$root/.venv/bin/mbmarl' reproduce --study any-field --scale quick --only \$only \
--first-seed \$seed --seeds 1 --out '$out' || exit; done; done"
    setsid nohup bash -c "$run" >> "$out.log" 2>&1 &
    echo "started: log $out.log" ;;
collect)
    mkdir -p "$cells"
    cp -n "$out"/cells/*.json "$cells/" 2>/dev/null || true
    [ -f "$out/reproduce.json" ] && cp -n "$out/reproduce.json" "$root/results/any-field/"
    echo "$(ls "$cells"/*.json 2>/dev/null | wc -l) of 1100 cells" ;;
*)
    echo "usage: bash results/any-field/cells.sh start|collect" >&2; exit 2 ;;
esac
