"""The command line itself: argparse's errors are one line (no usage block) and exit 2; an
interrupt that arrives while the parser is still being built (JAX's import: seconds) exits 130
like any other; a full disk or a read-only folder is the system's words in one line."""

from __future__ import annotations

import argparse
import errno
import os
import signal

import pytest

from mbmarl import cli
from mbmarl.support import interrupts


def _command(parser, *names):
    for name in names:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mbmarl: error:"), err
    return err[0]


@pytest.mark.parametrize("argv, says", [
    (["run", "--seeds", "abc"], "invalid int value: 'abc'"),
    (["run", "--no-such-flag"], "unrecognized arguments"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
    (["collect", "--episodes"], "expected one argument"),
    (["evaluate"], "required"),
])  # fmt: skip
def test_argparse_errors_are_one_line(capsys, argv, says):
    assert cli.main(argv) == 2
    line = one_error_line(capsys)
    assert says in line and "usage:" not in line


def test_help_still_prints_usage(capsys):
    assert cli.main(["run", "--help"]) == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupt_while_the_parser_is_built_exits_130(monkeypatch, capsys, sig):
    real = cli.build_parser

    def slow_start():  # the signal arrives during the imports that building the parser does
        os.kill(os.getpid(), sig)
        return real()

    monkeypatch.setattr(cli, "build_parser", slow_start)
    assert cli.main(["field", "stats", "--json"]) == 130
    assert "interrupted" in capsys.readouterr().err
    interrupts.clear()


def test_a_swallowed_interrupt_in_the_parser_still_stops_the_command(monkeypatch, capsys):
    real = cli.build_parser

    def swallowing():
        try:
            interrupts.handler(signal.SIGINT, None)
        except KeyboardInterrupt:
            pass  # what a garbage-collector callback does with it
        return real()

    monkeypatch.setattr(cli, "build_parser", swallowing)
    assert cli.main(["field", "stats", "--json"]) == 130
    interrupts.clear()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_system_errors_while_writing_are_one_line(tmp_path, monkeypatch, capsys, code):
    def broken(args):
        raise OSError(code, os.strerror(code), str(tmp_path / "f.npz"))

    parser = cli.build_parser()
    _command(parser, "field", "generate").set_defaults(func=broken)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main(["field", "generate", "--out", str(tmp_path / "f.npz")]) == 2
    line = one_error_line(capsys)
    assert os.strerror(code) in line and "f.npz" in line


def test_other_os_errors_are_not_hidden(monkeypatch):
    def bug(args):
        raise OSError(errno.EBADF, "a bug of ours")

    parser = cli.build_parser()
    _command(parser, "field", "stats").set_defaults(func=bug)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    with pytest.raises(OSError, match="a bug of ours"):
        cli.main(["field", "stats"])
