"""An interrupt that Python swallows (raised inside a finalizer, as in JAX's garbage-collector
callback) is still delivered at the next safe point, and no output folder is committed."""

from __future__ import annotations

import gc

import pytest

from mbmarl.artifacts.folders import atomic_folder, partial_folders
from mbmarl.support import interrupts

# the swallowed exceptions are the point: pytest reports each one as unraisable
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


class _SwallowsIt:
    def __del__(self):  # Python prints "Exception ignored" and carries on
        interrupts.handler(15, None)


@pytest.fixture(autouse=True)
def _no_pending():
    interrupts.clear()
    yield
    interrupts.clear()


def _swallowed():
    _SwallowsIt()
    gc.collect()


def test_a_swallowed_interrupt_is_raised_at_the_next_check():
    interrupts.check()  # nothing pending: a no-op
    _swallowed()
    with pytest.raises(KeyboardInterrupt):
        interrupts.check()


def test_a_swallowed_interrupt_never_commits_an_output_folder(tmp_path):
    out = tmp_path / "artifact"
    with pytest.raises(KeyboardInterrupt):
        with atomic_folder(out) as tmp:
            (tmp / "half.txt").write_text("x")
            _swallowed()
    assert not out.exists() and not partial_folders(out)


def test_the_cli_reports_a_swallowed_interrupt_as_interrupted(monkeypatch, capsys):
    """A command that finishes after its interrupt was swallowed still exits 130."""
    from mbmarl import cli

    parser = cli.build_parser()
    args, _ = parser.parse_known_args(["field", "stats"])
    args.func = lambda a: _swallowed() or 0
    monkeypatch.setattr(parser, "parse_known_args", lambda argv=None: (args, []))
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main(["field", "stats"]) == 130
    assert "interrupted" in capsys.readouterr().err
