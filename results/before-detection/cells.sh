#!/usr/bin/env bash
# The study's cells from a worktree of the study code's commit (b0e2414, after the plan's
# d8a9266), seed by seed (both experiments of seed 800, then 801, ...), one background
# process: `bash results/before-detection/cells.sh start [first seed]`;
# `bash results/before-detection/cells.sh collect` copies the finished cells into
# results/before-detection/cells. OUT (default: before-detection-run beside the checkout)
# holds the run; a cell cut off by the end of a session continues on the next start.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
study=before-detection plan=${PLAN:-b0e2414} total=380
out=${OUT:-$root/../before-detection-run}
. "$root/results/cells-lib.sh"
case "${1:-}" in
start)
    cells_prepare
    cells_launch "for seed in \$(seq ${2:-800} 809); do for only in searchers default; do" \
        "done; done" --scale quick --only '$only' --first-seed '$seed' --seeds 1 ;;
collect) cells_collect ;;
*) echo "usage: bash results/before-detection/cells.sh start [first seed]|collect" >&2; exit 2 ;;
esac
