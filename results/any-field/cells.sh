#!/usr/bin/env bash
# The study's cells from a worktree of the plan's commit (13d2eea), seed by seed (every
# experiment of seed 500, then 501, ...), one background process:
# `bash results/any-field/cells.sh start [first seed]`; `bash results/any-field/cells.sh collect`
# copies the finished cells into results/any-field/cells. OUT (default: any-field-run beside
# the checkout) holds the run.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
study=any-field plan=${PLAN:-13d2eea} total=1100
out=${OUT:-$root/../any-field-run}
. "$root/results/cells-lib.sh"
case "${1:-}" in
start)
    cells_prepare
    cells_launch "for seed in \$(seq ${2:-500} 509); do for only in searchers scaled oracle today; do" \
        "done; done" --scale quick --only '$only' --first-seed '$seed' --seeds 1 ;;
collect) cells_collect ;;
*) echo "usage: bash results/any-field/cells.sh start [first seed]|collect" >&2; exit 2 ;;
esac
