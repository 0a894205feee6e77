#!/usr/bin/env bash
# The speed benchmarks in one short call on whatever device JAX sees (meant for a GPU machine;
# it also runs, slowly, on the CPU). Prints one compact JSON line per benchmark and setting on
# stdout, progress on stderr:
#
#   {"benchmark": "devices", "jax_devices": [...], "backend": ..., ...}   what JAX saw
#   {"benchmark": "env", ...}                      benchmarks/bench_env.py
#   {"benchmark": "online", "seeds": K, ...}       benchmarks/bench_online.py, one per K
#   {"benchmark": "bcq", "batch_size": B, ...}     benchmarks/bench_bcq.py, one per batch size
#
# Every line carries "benchmark", "tiny" and "jax_devices" beside the benchmark's own JSON
# (bench_online's {"results": [...], "matmul_gflops": ...} shape is kept, with "seeds" added).
# Each benchmark runs in its own process (one that fails or runs out of memory, say at 1000
# seeds, does not take the others down); a failed one prints
# {"benchmark": ..., "error": ..., "rc": ...} and the rest still run; the exit code is 1 if any
# failed. Where d3rlpy is not installed (a GPU machine's image has none), the BCQ line is ours
# only: "mode": "ours_only", "d3rlpy_installed": false, every d3rlpy figure null.
#
# Usage:  bash benchmarks/gpu.sh [--tiny]
#   --tiny or MBMARL_BENCH_TINY=1   tiny sizes, seconds on a CPU (what tests/test_benchmarks.py
#                                   runs) and XLA's cheapest compilation: the numbers mean
#                                   nothing
#   PYTHON=/path/to/python          interpreter (default: .venv/bin/python if there, else python3;
#                                   src/ is put on PYTHONPATH when mbmarl is not installed)
#   MBMARL_BENCH_SEEDS="1 10 100 1000"    online seed counts
#   MBMARL_BENCH_ALGORITHMS="mbmarl maac reinforce"   online learners
#   MBMARL_BENCH_ENV_ARGS, MBMARL_BENCH_ONLINE_ARGS, MBMARL_BENCH_BCQ_ARGS
#                                   replace each script's size options (see each script's --help)
#   MBMARL_BENCH_TIMEOUT=600        seconds allowed to each benchmark process
set -u

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT" || exit 2

TINY="${MBMARL_BENCH_TINY:-0}"
for arg in "$@"; do
  case "$arg" in
    --tiny) TINY=1 ;;
    -h | --help)
      sed -n '2,/^set -u/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
      exit 0
      ;;
    *)
      echo "mbmarl: error: gpu.sh: unknown argument $arg (try --help)" >&2
      exit 2
      ;;
  esac
done
case "$TINY" in 1 | true | yes) TINY=1 ;; *) TINY=0 ;; esac

PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
has() { "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('$1') is None)" \
  >/dev/null 2>&1; }
if ! has mbmarl; then
  export PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"
fi

if [ "$TINY" = 1 ]; then
  SEEDS="${MBMARL_BENCH_SEEDS:-1 2}"
  ALGORITHMS="${MBMARL_BENCH_ALGORITHMS:-reinforce}"
  ENV_ARGS="${MBMARL_BENCH_ENV_ARGS:---agents 64 --steps 10 --repeats 1}"
  ONLINE_ARGS="${MBMARL_BENCH_ONLINE_ARGS:---agents 2 --max-steps 5 --episodes 1}"
  BCQ_ARGS="${MBMARL_BENCH_BCQ_ARGS:---batch-sizes 32 --updates 20 --transitions 500 --max-steps 50 --eval-episodes 1}"
  # XLA's cheapest compilation: tiny runs are all compile time (unless XLA_FLAGS is set)
  export XLA_FLAGS="${XLA_FLAGS:---xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true}"
else
  SEEDS="${MBMARL_BENCH_SEEDS:-1 10 100 1000}"
  ALGORITHMS="${MBMARL_BENCH_ALGORITHMS:-mbmarl maac reinforce}"
  ENV_ARGS="${MBMARL_BENCH_ENV_ARGS:---agents 65536 --steps 1000 --repeats 3}"
  ONLINE_ARGS="${MBMARL_BENCH_ONLINE_ARGS:---agents 4 --max-steps 1000 --episodes 1}"
  BCQ_ARGS="${MBMARL_BENCH_BCQ_ARGS:---batch-sizes 32 256 --updates 20000 --transitions 200000}"
fi
LIMIT="${MBMARL_BENCH_TIMEOUT:-600}"

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
FAILED=0

# emit NAME RC OUT_FILE EXTRA_JSON: the benchmark's stdout as compact lines (a JSON list gives
# one line per element), each with "benchmark", "tiny", "jax_devices" and EXTRA_JSON's keys.
EMIT_PY='
import json, sys
name, rc, path, extra = sys.argv[1], int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
head = {"benchmark": name, "tiny": sys.argv[5] == "1", "jax_devices": json.loads(sys.argv[6])}
text = open(path).read()
try:
    out = json.loads(text) if rc == 0 else None
except ValueError as e:
    rc, out = 1, None
    extra["error"] = f"output is not JSON: {e}"
if out is None:
    extra.setdefault("error", f"exited with code {rc}" + (" (timed out)" if rc in (124, 137) else ""))
    print(json.dumps({**head, **extra, "rc": rc}, separators=(",", ":")))
    sys.exit(1)
for row in out if isinstance(out, list) else [out]:
    print(json.dumps({**head, **extra, **row}, separators=(",", ":")), flush=True)
'

run_bench() { # run_bench NAME EXTRA_JSON SCRIPT ARGS...: one benchmark process, then its lines
  local name="$1" extra="$2" rc
  shift 2
  echo "gpu.sh: $name: $PY $*" >&2
  if command -v timeout >/dev/null 2>&1; then
    timeout "$LIMIT" "$PY" "$@" --json >"$TMP/out" </dev/null
  else
    "$PY" "$@" --json >"$TMP/out" </dev/null
  fi
  rc=$?
  "$PY" -c "$EMIT_PY" "$name" "$rc" "$TMP/out" "$extra" "$TINY" "$DEVICES" || FAILED=1
}

# What JAX sees, from a process of its own (JAX holds the GPU while its process lives).
PROBE='
import json, jax
devs = jax.devices()
print(json.dumps({"jax_devices": [str(d) for d in devs], "backend": jax.default_backend(),
                  "device_kinds": sorted({d.device_kind for d in devs}),
                  "jax_version": jax.__version__}))
'
if ! PROBED="$("$PY" -c "$PROBE" </dev/null)"; then
  echo "{\"benchmark\":\"devices\",\"error\":\"jax could not be imported by $PY\",\"rc\":1}"
  exit 1
fi
DEVICES="$("$PY" -c 'import json, sys; print(json.dumps(json.loads(sys.argv[1])["jax_devices"]))' "$PROBED")"
"$PY" -c '
import json, sys
d = json.loads(sys.argv[1])
print(json.dumps({"benchmark": "devices", "tiny": sys.argv[2] == "1", **d}, separators=(",", ":")))
' "$PROBED" "$TINY"

# shellcheck disable=SC2086  # the *_ARGS are word lists on purpose
run_bench env '{}' benchmarks/bench_env.py $ENV_ARGS

for k in $SEEDS; do
  # shellcheck disable=SC2086
  run_bench online "{\"seeds\":$k}" benchmarks/bench_online.py --seeds "$k" \
    --algorithms $ALGORITHMS $ONLINE_ARGS
done

if has d3rlpy; then
  # shellcheck disable=SC2086
  run_bench bcq '{"d3rlpy_installed":true}' benchmarks/bench_bcq.py $BCQ_ARGS
else
  echo "gpu.sh: bcq: d3rlpy is not installed for $PY: our side only" >&2
  # shellcheck disable=SC2086
  run_bench bcq '{"d3rlpy_installed":false}' benchmarks/bench_bcq.py --ours-only $BCQ_ARGS
fi

exit "$FAILED"
