"""The ``mbmarl`` command: a thin face over the library API.

Numbers go to stdout (one JSON object with ``--json``); progress and logs go to stderr.
Any :class:`InputError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import errno
import os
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

# only what installing the interrupt handlers needs, before JAX loads (see entry): the
# subcommands' modules, which import it (seconds), are imported by build_parser
from mbmarl.support import interrupts  # noqa: E402
from mbmarl.support.errors import InputError  # noqa: E402

# what the machine, not the input, can make fail at any write: reported, not a traceback
SYSTEM_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                 errno.ENAMETOOLONG, errno.EMFILE, errno.EIO}


def build_parser():
    """The whole command line (an ``argparse.ArgumentParser``); this imports JAX."""
    from mbmarl.cli import bench, data, deploy, export, fields, reproduce, run
    from mbmarl.cli.common import ScriptParser

    ap = ScriptParser(prog=__name__.split(".")[0], description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="store_true", help="print the version and exit")
    sub = ap.add_subparsers(dest="command", required=True)
    for module in (fields, run, reproduce, data, export, deploy, bench):
        module.add_parsers(sub)
    return ap


def entry() -> None:
    """The console script and ``python -m mbmarl.cli``. Its first instruction installs the
    interrupt handlers, before anything imports JAX: a signal during the imports (seconds) is
    then an interrupt like any other, never a traceback, a kill without a word (SIGTERM's
    default) or a Ctrl-C that JAX's garbage-collector callback swallows. An interrupted command
    leaves with ``os._exit`` once its own cleanup is done: the interpreter's teardown while
    XLA's threads are still compiling or running crashed it (SIGSEGV instead of exit code 130)."""
    try:
        interrupts.install()
        rc = _main(None)
        interrupts.settle()
    except KeyboardInterrupt:  # outside _main's own guard
        rc = _interrupted(None)
    interrupts.settle()
    sys.stdout.flush()
    sys.stderr.flush()
    if rc == 130:
        os._exit(130)
    sys.exit(rc)


def main(argv=None) -> int:
    """``mbmarl argv`` in this process: the exit code; an interrupt from an earlier call (or
    a test) is forgotten."""
    interrupts.clear()
    try:
        return _main(argv)
    finally:
        interrupts.clear()  # reported: it may not stop what the caller does next


def _interrupted(exc) -> int:
    """An interrupt, or whatever it broke on its way (an import cut in half, an error JAX
    made of it): one line and exit code 130; an error of ours keeps its words. It stays
    pending, so that a second signal cannot cut short the way out (see interrupts.handler)."""
    why = f" ({exc})" if isinstance(exc, InputError) else ""
    print(f"mbmarl: interrupted{why}", file=sys.stderr)
    return 130


def _main(argv) -> int:
    # first of all (building the parser imports JAX, seconds): an interrupt at any time cleans
    # up like Ctrl-C, no half-written output (and never an interrupt lost, see interrupts)
    saved = interrupts.install()
    try:
        if (sys.argv[1:] if argv is None else list(argv)) == ["--version"]:
            from mbmarl import __version__

            print(f"mbmarl {__version__}")  # answered before the parser imports every command
            return 0
        parser = build_parser()
        args, rest = parser.parse_known_args(argv)
        if rest and not getattr(args, "takes_rest", False):
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        args.rest = rest
        interrupts.check()  # one that came during the imports (and was swallowed): no work
        rc = args.func(args)
        interrupts.check()
        return rc
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except BaseException as exc:
        if interrupts.pending():
            return _interrupted(exc)
        return _failed(exc)
    finally:
        interrupts.restore(saved)


def _failed(exc: BaseException) -> int:
    if isinstance(exc, InputError):
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        return 2
    from mbmarl.support.optional import missing

    if (why := missing(exc)) is not None:  # an extra the command needs, not installed
        print(f"mbmarl: error: {why}", file=sys.stderr)
        return 2
    if isinstance(exc, SystemExit):  # argparse: --help (0), or its one-line error (2)
        return exc.code if isinstance(exc.code, int) else 0
    # a full disk, a folder taken away: the system's words, one line
    if isinstance(exc, OSError) and exc.errno in SYSTEM_ERRORS:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"mbmarl: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    raise exc


if __name__ == "__main__":
    entry()
