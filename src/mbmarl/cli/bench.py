"""``mbmarl bench env | online | bcq``: thin entries to the scripts in the checkout's
``benchmarks/`` folder (they are not part of the installed package; the BCQ comparison needs
the optional ``bench`` extra, see ``make bench-bcq``). ``mbmarl bench deploy`` is the library's
own (:mod:`mbmarl.deploy.bench`)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

from mbmarl.algos.registry import BCQ
from mbmarl.cli import deploy
from mbmarl.support.errors import InputError

SCRIPTS = {
    "env": ("bench_env.py", "plume environment agent-steps per second"),
    "online": ("bench_online.py", "online training agent-steps per second"),
    BCQ: ("bench_bcq.py", "our discrete BCQ vs d3rlpy's (needs make bench-bcq)"),
}


def benchmarks_dir() -> Path:
    return Path(__file__).resolve().parents[3] / "benchmarks"


def cmd_bench(args) -> int:
    script = benchmarks_dir() / SCRIPTS[args.bench_command][0]
    if not script.is_file():
        raise InputError(f"{script}: benchmarks run from a source checkout (not found)")
    argv = sys.argv
    sys.argv = [str(script), *args.rest]
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = argv
    return 0


def add_parsers(sub) -> None:
    be = sub.add_parser("bench", help="benchmarks that print numbers (benchmarks/*.py)")
    bsub = be.add_subparsers(dest="bench_command", required=True)
    for name, (script, text) in SCRIPTS.items():
        p = bsub.add_parser(
            name, help=f"{text} (options: benchmarks/{script} --help)", add_help=False
        )
        p.set_defaults(func=cmd_bench, rest=[], takes_rest=True)
    deploy.add_bench_parser(bsub)
