#!/usr/bin/env bash
# The study's cells from a worktree of the plan's commit (c72f2f7), one background process (the
# 4-agent cells first, then the rest): `bash results/paper-budget/cells.sh start`;
# `bash results/paper-budget/cells.sh collect` copies the finished cells into
# results/paper-budget/cells. OUT (default: paper-budget-run beside the checkout) holds the run.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
study=paper-budget plan=c72f2f7 total=30
out=${OUT:-$root/../paper-budget-run}
. "$root/results/cells-lib.sh"
case "${1:-}" in
start) cells_prepare; cells_launch 'for only in fig4b fig5; do' done --scale paper --only '$only' ;;
collect) cells_collect ;;
*) echo "usage: bash results/paper-budget/cells.sh start|collect" >&2; exit 2 ;;
esac
