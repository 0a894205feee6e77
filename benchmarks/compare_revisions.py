"""Online training speed of two revisions, measured in one run: only ratios from one run count.

    python benchmarks/compare_revisions.py [--base REV] [--rounds 2] [-- bench_online options]

Checks out ``--base`` (default ``HEAD``: the last commit, against the working tree) into a
temporary git worktree, then runs this working tree's ``benchmarks/bench_online.py`` against the
base's package and against the working tree's package, alternating ``--rounds`` times so that
both see the same load, and prints each revision's best agent-steps/s per (algorithm, seeds) and
the ratio new / base (one JSON object with ``--json``). The base must have the algorithm
registry and the loop kit (the revisions from the registry redesign on).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "bench_online.py"


def run_bench(src: Path, extra: list[str]) -> dict:
    env = {"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, str(BENCH), *extra, "--json"],
        env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"mbmarl: error: bench_online failed on {src}: {out.stderr.strip()}")
    return json.loads(out.stdout)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    best: dict = {"base": {}, "new": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(tree),
                        args.base], check=True)  # fmt: skip
        try:
            for _ in range(args.rounds):
                for label, src in (("base", tree / "src"), ("new", ROOT / "src")):
                    for r in run_bench(src, extra)["results"]:
                        key = f"{r['algorithm']}/{r['seeds']}"
                        best[label][key] = max(best[label].get(key, 0.0), r["agent_steps_per_s"])
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           check=False)  # fmt: skip
    rows = [
        {"case": k, "base": best["base"][k], "new": v, "ratio": v / best["base"][k]}
        for k, v in best["new"].items()
    ]
    if args.json:
        print(json.dumps({"base": args.base, "rows": rows}))
    else:
        print(f"{'algorithm/seeds':<18} {'base':>12} {'new':>12} {'ratio':>7}   (agent-steps/s)")
        for r in rows:
            print(f"{r['case']:<18} {r['base']:>12.0f} {r['new']:>12.0f} {r['ratio']:>7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
