"""Progress on stderr between compiled chunks: a rich bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time

from mbmarl.support import interrupts


class Progress:
    def __init__(self, total: int, label: str, quiet: bool = False):
        self.total, self.label, self.quiet = total, label, quiet
        self.t0 = time.perf_counter()
        self._bar = None
        if not quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                "[bold]{task.description}",
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                "{task.fields[note]}",
                console=Console(stderr=True),
            )
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, note="")

    def update(self, done: int, note: str = "") -> None:
        interrupts.check()  # between chunks: a safe point to deliver a swallowed interrupt
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=done, note=note)
        else:
            elapsed = time.perf_counter() - self.t0
            print(
                f"{self.label}: {done}/{self.total} ({elapsed:.0f} s) {note}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
