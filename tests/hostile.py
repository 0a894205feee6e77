"""What every hostile-input test asserts: one error line, exit 2, the folder untouched."""

from __future__ import annotations

from pathlib import Path

from mbmarl import cli


def snapshot(folder: Path) -> dict:
    """Every entry under ``folder`` (links as links): size, mtime, whether a folder."""
    return {
        str(p.relative_to(folder)): (p.lstat().st_size, p.lstat().st_mtime_ns, p.is_dir())
        for p in sorted(folder.rglob("*"))
    }


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mbmarl: error:"), err
    assert "Traceback" not in err[0]
    return err[0]


def refused(argv, folder: Path, capsys, *needles) -> str:
    """``mbmarl argv`` exits 2 with one error line holding every needle; ``folder`` as it was."""
    before = snapshot(folder)
    rc = cli.main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc == 2, captured.err
    assert len(lines) == 1 and lines[0].startswith("mbmarl: error:"), lines
    assert "Traceback" not in captured.err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert snapshot(folder) == before
    return lines[0]
