"""SIGTERM and Ctrl-C as ``KeyboardInterrupt``, delivered even where Python swallows it.

A signal handler's exception is raised wherever the main thread happens to be. When that is a
finalizer or a garbage-collector callback (JAX runs one on every collection), Python prints
"Exception ignored" and carries on, and the command would finish as if never interrupted. So
the handler also leaves the interrupt pending, and :func:`check` raises it again at the next
safe point: every progress line and the commit of every output folder.
"""

from __future__ import annotations

_pending = False


def handler(signum, frame):
    global _pending
    _pending = True
    raise KeyboardInterrupt


def check() -> None:
    """Raise the interrupt that arrived and was swallowed (a no-op when none is pending)."""
    if _pending:
        raise KeyboardInterrupt


def clear() -> None:
    global _pending
    _pending = False
