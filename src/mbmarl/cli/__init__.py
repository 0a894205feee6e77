"""The ``mbmarl`` command: a thin face over the library API.

Numbers go to stdout (one JSON object with ``--json``); progress and logs go to stderr.
Any :class:`MbmarlError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys


def _compile_cache() -> None:
    """XLA's persistent compilation cache for the command (a second run of the same settings
    skips most compiling): ``$XDG_CACHE_HOME/mbmarl/jax`` (default ``~/.cache``), unless
    ``JAX_COMPILATION_CACHE_DIR`` names another or ``MBMARL_COMPILE_CACHE=0``. Set before JAX
    loads."""
    if os.environ.get("MBMARL_COMPILE_CACHE", "1") == "0":
        return
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(base, "mbmarl", "jax"))


_compile_cache()

from mbmarl.cli import bench, data, deploy, fields, reproduce, run  # noqa: E402
from mbmarl.cli.common import ScriptParser  # noqa: E402
from mbmarl.support import interrupts  # noqa: E402
from mbmarl.support.errors import MbmarlError  # noqa: E402

# what the machine, not the input, can make fail at any write: reported, not a traceback
SYSTEM_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                 errno.ENAMETOOLONG, errno.EMFILE, errno.EIO}


def build_parser() -> argparse.ArgumentParser:
    ap = ScriptParser(prog=__name__.split(".")[0], description=__doc__.splitlines()[0])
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
    # first of all (building the parser imports JAX, seconds): an interrupt at any time cleans
    # up like Ctrl-C, no half-written output (and never an interrupt lost, see interrupts)
    interrupts.clear()
    before = {s: signal.signal(s, interrupts.handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        parser = build_parser()
        args, rest = parser.parse_known_args(argv)
        if rest and not getattr(args, "takes_rest", False):
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        args.rest = rest
        rc = args.func(args)
        interrupts.check()
        return rc
    except MbmarlError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # argparse: --help (0), or its one-line error (2)
        return exc.code if isinstance(exc.code, int) else 0
    except KeyboardInterrupt:
        interrupts.clear()
        print("mbmarl: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a full disk, a folder taken away: the system's words, one line
        if exc.errno not in SYSTEM_ERRORS:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"mbmarl: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        for s, h in before.items():
            if h is not None:
                signal.signal(s, h)


if __name__ == "__main__":
    entry()
