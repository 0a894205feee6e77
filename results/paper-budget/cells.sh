#!/usr/bin/env bash
# The study's cells, run or gone on with, from a worktree of the plan's commit (c72f2f7), as one
# background process (the 4-agent cells first, then the rest): `bash results/paper-budget/cells.sh start`.
# `bash results/paper-budget/cells.sh collect` copies the finished cells into results/paper-budget/cells
# (a cell is written whole the moment it finishes; the run skips the cells already there).
# OUT (default: a folder paper-budget-run beside the checkout) holds the run's folder and log.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
plan=c72f2f7
wt=${WORKTREE:-/tmp/mbmarl-paper-budget-$plan}
out=${OUT:-$root/../paper-budget-run}
cells=$root/results/paper-budget/cells
case "${1:-}" in
start)
    [ -d "$wt/src" ] || git -C "$root" worktree add -f "$wt" "$plan" --detach
    if [ -f "$root/results/paper-budget/reproduce.json" ]; then  # cells made earlier
        mkdir -p "$out/cells"
        cp -n "$root/results/paper-budget/reproduce.json" "$out/"
        cp -n "$cells"/*.json "$out/cells/" 2>/dev/null || true
    fi
    run="cd '$wt' && for only in fig4b fig5; do PYTHONPATH='$wt/src' nice -n 5 '$root/.venv/bin/mbmarl' \
reproduce --study paper-budget --scale paper --only \$only --out '$out' || exit; done"
    setsid nohup bash -c "$run" >> "$out.log" 2>&1 &
    echo "started: log $out.log" ;;
collect)
    mkdir -p "$cells"
    cp -n "$out"/cells/*.json "$cells/" 2>/dev/null || true
    echo "$(ls "$cells"/*.json 2>/dev/null | wc -l) of 30 cells" ;;
*)
    echo "usage: bash results/paper-budget/cells.sh start|collect" >&2; exit 2 ;;
esac
