"""The ``mbmarl`` command: a thin face over the library API.

Numbers go to stdout (one JSON object with ``--json``); progress and logs go to stderr.
Any :class:`MbmarlError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import signal
import sys

from mbmarl.cli import bench, data, deploy, fields, reproduce, run
from mbmarl.errors import MbmarlError


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mbmarl", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for module in (fields, run, reproduce, data, deploy, bench):
        module.add_parsers(sub)
    return ap


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if rest and not getattr(args, "takes_rest", False):
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    signal.signal(signal.SIGTERM, _interrupt)  # clean up like Ctrl-C: no half-written output
    try:
        return args.func(args)
    except MbmarlError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mbmarl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
