#!/usr/bin/env bash
# `make run` from cold for each revision named, one after the other: a fresh clone of this
# checkout at that revision, an empty XDG_CACHE_HOME (no XLA compile cache, no pip downloads),
# the wall time of the whole command and of the job (its "run folder: ... (N s)" line).
#   bash benchmarks/cold_make_run.sh OLD NEW NEW OLD
# Name each revision twice, in both orders: this host's speed moves by up to 2x within an hour.
set -u
here=$(cd "$(dirname "$0")/.." && pwd)
for rev in "$@"; do
    dir=$(mktemp -d)/clone
    git clone -q "$here" "$dir" && git -C "$dir" checkout -q "$rev" || exit 2
    log=$dir.log
    start=$(date +%s.%N)
    (cd "$dir" && XDG_CACHE_HOME=$(mktemp -d) make run > "$log" 2>&1)
    rc=$?
    end=$(date +%s.%N)
    job=$(grep -o "run folder: .* ([0-9]* s)" "$log" | grep -o "[0-9]* s)$" | tr -d ')')
    printf '%s rc=%s make run %.1f s, job %s, venv %s\n' "$rev" "$rc" \
        "$(echo "$end - $start" | bc)" "${job:-?}" "$(du -sh "$dir/.venv" | cut -f1)"
done
