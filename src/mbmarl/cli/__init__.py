"""The ``mbmarl`` command: a thin face over the library API.

Numbers go to stdout (one JSON object with ``--json``); progress and logs go to stderr.
Any :class:`MbmarlError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from mbmarl import interrupts
from mbmarl.cli import bench, data, deploy, fields, reproduce, run
from mbmarl.errors import MbmarlError


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=__name__.split(".")[0], description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for module in (fields, run, reproduce, data, deploy, bench):
        module.add_parsers(sub)
    return ap


def entry() -> None:
    """The console script and ``python -m mbmarl.cli``. An interrupted command leaves with
    ``os._exit`` once its own cleanup is done: the interpreter's teardown while XLA's threads
    are still compiling or running crashed it (SIGSEGV instead of exit code 130)."""
    rc = main()
    if rc == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(rc)


def main(argv=None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if rest and not getattr(args, "takes_rest", False):
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    # clean up like Ctrl-C: no half-written output (and never an interrupt lost, see interrupts)
    interrupts.clear()
    before = {s: signal.signal(s, interrupts.handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        rc = args.func(args)
        interrupts.check()
        return rc
    except MbmarlError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        interrupts.clear()
        print("mbmarl: interrupted", file=sys.stderr)
        return 130
    finally:
        for s, h in before.items():
            if h is not None:
                signal.signal(s, h)


if __name__ == "__main__":
    entry()
