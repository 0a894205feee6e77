#!/usr/bin/env bash
# The study's cells from a worktree of the study code's commit (b9a9e9b, after the plan's), seed by seed (stage 1's three worlds x three cells for seed 610,
# then 611, ...; then stage 2 likewise), one background process:
# `bash results/strong-behaviors/cells.sh start [stage1|stage2|both] [first seed]`;
# `bash results/strong-behaviors/cells.sh collect` copies the finished cells into
# results/strong-behaviors/cells. OUT (default: strong-behaviors-run beside the checkout) holds
# the run (a first seed applies to each stage named; finished cells are skipped on a rerun).
# Stage 1's report is final for family S whether or not stage 2 runs.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
study=strong-behaviors plan=b9a9e9b total=330
out=${OUT:-$root/../strong-behaviors-run}
. "$root/results/cells-lib.sh"
case "${1:-}" in
start)
    case "${2:-both}" in
    stage1 | stage2) stages=$2 ;;
    both) stages="stage1 stage2" ;;
    *) echo "usage: bash results/strong-behaviors/cells.sh start [stage1|stage2|both] [first seed]" >&2; exit 2 ;;
    esac
    cells_prepare
    cells_launch "for only in $stages; do for seed in \$(seq ${3:-610} 619); do" "done; done" \
        --scale quick --only '$only' --first-seed '$seed' --seeds 1 ;;
collect) cells_collect ;;
*) echo "usage: bash results/strong-behaviors/cells.sh start [stage1|stage2|both] [first seed]|collect" >&2; exit 2 ;;
esac
