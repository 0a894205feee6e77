"""SIGTERM and Ctrl-C as ``KeyboardInterrupt``, delivered even where Python swallows it.

A signal handler's exception is raised wherever the main thread happens to be. When that is a
finalizer or a garbage-collector callback (JAX runs one on every collection), Python prints
"Exception ignored" and carries on, and the command would finish as if never interrupted. So
the handler also leaves the interrupt pending, and :func:`check` raises it again at the next
safe point: every progress line and the commit of every output folder. While the handlers are
installed, such a swallowed interrupt is not printed either (it would be a traceback on stderr;
the pending interrupt is reported once, by the command).

This module imports nothing heavy: the ``mbmarl`` command installs the handlers with it before
it imports JAX (seconds), so an interrupt during the imports is not lost either; it is acted on
once they are done, before any work.
"""

from __future__ import annotations

import functools
import signal
import sys

SIGNALS = (signal.SIGTERM, signal.SIGINT)
_pending = False


# the import system's own frames (frozen, or from source)
IMPORTING = frozenset({"_frozen_importlib", "_frozen_importlib_external",
                       "importlib._bootstrap", "importlib._bootstrap_external"})


def _importing(frame) -> bool:
    while frame is not None:
        if frame.f_globals.get("__name__") in IMPORTING:
            return True
        frame = frame.f_back
    return False


def handler(signum, frame):
    global _pending
    if _pending:
        # the first one is being acted on: raising again could cut short the cleanup it runs
        # (removing a half-written output folder)
        return
    _pending = True
    # inside an import it waits for the next check: raised in the middle of an extension's
    # initialization (jaxlib's, from C++) it aborts the whole process (SIGABRT, a traceback)
    if not _importing(frame):
        raise KeyboardInterrupt


def _noted(signum, frame):
    global _pending
    _pending = True


def settle() -> None:
    """From now on a signal is noted and nothing more: the command's outcome is decided (its
    output committed or cleaned up), and an interrupt on the way out would be a traceback."""
    for s in SIGNALS:
        signal.signal(s, _noted)


def pending() -> bool:
    """Whether an interrupt arrived since the last :func:`clear`."""
    return _pending


def check() -> None:
    """Raise the interrupt that arrived and was swallowed (a no-op when none is pending)."""
    if _pending:
        raise KeyboardInterrupt


def clear() -> None:
    global _pending
    _pending = False


def _quiet_hook(unraisable, _default):
    """``sys.unraisablehook`` while installed: our own swallowed interrupt is silent (it stays
    pending); anything else goes to the hook that was there before (pytest has its own)."""
    if not (_pending and isinstance(unraisable.exc_value, KeyboardInterrupt)):
        _default(unraisable)


def install() -> tuple:
    """Route SIGTERM and SIGINT to :func:`handler`; returns what :func:`restore` needs."""
    before = {s: signal.signal(s, handler) for s in SIGNALS}
    hook = sys.unraisablehook
    if getattr(hook, "func", None) is not _quiet_hook:
        sys.unraisablehook = functools.partial(_quiet_hook, _default=hook)
    return before, hook


def restore(saved: tuple) -> None:
    before, hook = saved
    for s, h in before.items():
        if h is not None:
            signal.signal(s, h)
    sys.unraisablehook = hook
