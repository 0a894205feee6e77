#!/usr/bin/env bash
# The study's cells, run or gone on with, from a worktree of the plan's commit (350aa7c), as three
# background processes: `bash results/generalist/cells.sh start`.
# `bash results/generalist/cells.sh collect` copies the finished cells into results/generalist/cells
# (a cell is written whole the moment it finishes; the runs skip the cells already there).
# OUT (default: a folder gen beside the checkout) holds the runs' folders and logs.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
plan=350aa7c
wt=${WORKTREE:-/tmp/mbmarl-generalist-$plan}
out=${OUT:-$root/../gen}
cells=$root/results/generalist/cells
case "${1:-}" in
start)
    [ -d "$wt/src" ] || git -C "$root" worktree add -f "$wt" "$plan" --detach
    # the learned cells by seed halves (400-404, 405-409) and the searcher cells: three processes
    for part in learned learned2 searchers; do
        case $part in
            learned) args=(--only learned --seeds 5) ;;
            learned2) args=(--only learned --first-seed 405 --seeds 5) ;;
            searchers) args=(--only searchers) ;;
        esac
        mkdir -p "$out/$part/cells"
        cp -n "$root/results/generalist/reproduce.json" "$out/$part/"  # a reproduction folder
        cp -n "$cells"/*.json "$out/$part/cells/" 2>/dev/null || true
        (cd "$wt" && PYTHONPATH="$wt/src" setsid nohup "$root/.venv/bin/mbmarl" reproduce \
            --study generalist --scale quick "${args[@]}" --out "$out/$part" \
            >> "$out/$part.log" 2>&1 &)
    done
    echo "started: logs $out/learned.log, $out/learned2.log, $out/searchers.log" ;;
collect)
    mkdir -p "$cells"
    for part in learned learned2 searchers; do
        cp -n "$out/$part"/cells/*.json "$cells/" 2>/dev/null || true
    done
    echo "$(grep -l '"kind": "transfer"' "$cells"/*.json | wc -l) of 30 learned cells," \
         "$(grep -l '"kind": "run"' "$cells"/*.json | wc -l) of 120 searcher cells" ;;
*)
    echo "usage: bash results/generalist/cells.sh start|collect" >&2; exit 2 ;;
esac
