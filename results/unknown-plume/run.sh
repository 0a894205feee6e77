#!/usr/bin/env bash
# The unknown-plume measurement (issue 21): the default searcher (plume knobs withheld), the
# knobs given (the oracle on generated fields; the true knobs passed by hand on survey-c,
# which carries none) and gradient ascent, 4 agents, p 0.5, greedy, on the evaluation stream
# of seed 1 (the searcher's choices were made on other starts). CONDS="plus-half manhattan
# plain" measures each choice against the default on the same starts. Resumable: a finished cell
# (one JSON per field and condition) is skipped. Run from the repository root.
set -euo pipefail
out=${OUT:-results/unknown-plume/cells}
mkdir -p "$out"
trials=${TRIALS:-16}
declare -A F=([default]="" [plume-b]=results/science/fields/plume-b.npz
              [survey-c]=results/science/fields/survey-c.csv
              [plume-d]=results/unknown-plume/fields/plume-d.npz
              [plume-e]=results/unknown-plume/fields/plume-e.npz)
# survey-c's generator knobs (results/science/fields/make_fields.sh), as field_knobs reads them
SURVEY_KNOBS=(--set current=0.063 --set heading=-0.2 --set diffusivity=0.11 --set threshold=0.001)
for field in ${FIELDS:-default plume-b survey-c plume-d plume-e}; do
  args=(--agents 4 --comm-loss 0.5 --trials "$trials" --seed 1 --json)
  [ -n "${F[$field]}" ] && args+=(--field "${F[$field]}")
  for cond in ${CONDS:-withheld given gradient}; do
    cell="$out/$field-$cond.json"
    [ -s "$cell" ] && continue
    case $cond in
      withheld) cmd=(mbmarl baseline infotaxis "${args[@]}") ;;
      given) if [ "$field" = survey-c ]; then
               cmd=(mbmarl baseline infotaxis "${args[@]}" --set model=known "${SURVEY_KNOBS[@]}")
             else cmd=(mbmarl baseline infotaxis "${args[@]}" --set model=known); fi ;;
      gradient) cmd=(mbmarl baseline gradient "${args[@]}") ;;
      # the choices, each against the default (withheld) on the same starts
      plus-half) cmd=(mbmarl baseline infotaxis "${args[@]}" --set aware_offset=0.5) ;;
      manhattan) cmd=(mbmarl baseline infotaxis "${args[@]}" --set distance=manhattan) ;;
      plain) cmd=(mbmarl baseline infotaxis "${args[@]}" --set space_aware=false) ;;
    esac
    start=$(date +%s)
    "${cmd[@]}" > "$cell.tmp"
    python3 - "$cell.tmp" "$field" "$cond" "$(( $(date +%s) - start ))" "${cmd[*]}" <<'PY'
import json, sys
path, field, cond, secs, cmd = sys.argv[1:]
row = json.load(open(path)) | {"field": field, "condition": cond, "seconds": int(secs),
                               "command": cmd}
json.dump(row, open(path, "w"), indent=1)
PY
    mv "$cell.tmp" "$cell"
    echo "$field $cond: $(cat "$cell" | tr -d '\n' | cut -c1-200)"
  done
done
