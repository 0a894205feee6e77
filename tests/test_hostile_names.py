"""Hostile names: a run name, a resume name or a lock never reaches outside its folder, and no
file of a user's is ever opened for writing (each case: exit 2, one line, nothing changed)."""

from __future__ import annotations

import os

import pytest
from hostile import one_error_line

from mbmarl import cli
from mbmarl.artifacts.folders import inside, name_lock, safe_name
from mbmarl.support.errors import InputError

TINY = ["--env", "grid", "--agents", "2", "--max-steps", "5", "--seeds", "1",
        "--online-episodes", "1", "--eval-trials", "1", "--set", "algorithms=[random]"]  # fmt: skip

BAD_NAMES = ["..", ".", "", "/../poetry", "../poetry", "a/b", "/tmp/x", ".hidden", "-x",
             "x" * 300, "a\0b", "ä/..", "name with space"]  # fmt: skip


def tree(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}



@pytest.fixture
def user_files(tmp_path, monkeypatch):
    """A user's project beside the runs folder: what traversal used to truncate."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "poetry.lock").write_text("a user's lock file\n")
    (tmp_path / "runs").mkdir()
    return tmp_path


@pytest.mark.parametrize("name", BAD_NAMES)
def test_a_bad_resume_name_is_refused_and_touches_nothing(user_files, capsys, name):
    before = tree(user_files)
    rc = cli.main(["run", f"--resume={name}", "--runs-dir", "runs"])
    assert rc == 2
    assert "must be a plain name" in one_error_line(capsys)
    assert tree(user_files) == before


@pytest.mark.parametrize("name", ["..", "../poetry", "/tmp/evil", ".hidden", "x" * 300])
def test_a_bad_run_name_is_refused_before_any_work(user_files, capsys, name):
    before = tree(user_files)
    rc = cli.main(["run", *TINY, "--runs-dir", "runs", f"--name={name}"])
    assert rc == 2
    assert "must be a plain name" in one_error_line(capsys)
    assert tree(user_files) == before


def test_a_bad_name_with_tensorboard_is_refused_too(user_files, capsys):
    rc = cli.main(["run", "--resume", "../x", "--runs-dir", "runs", "--tensorboard", "tb"])
    assert rc == 2 and "must be a plain name" in one_error_line(capsys)
    assert not (user_files / "tb").exists() and not (user_files / "x").exists()


def test_the_lock_is_never_truncated_nor_followed(tmp_path):
    (tmp_path / ".r.lock").write_text("kept")
    with name_lock(tmp_path, "r"):
        pass
    assert (tmp_path / ".r.lock").read_text() == "kept"

    victim = tmp_path / "victim.txt"
    victim.write_text("a user's file")
    os.symlink(victim, tmp_path / ".s.lock")
    with pytest.raises(InputError, match="cannot be used as a lock"), name_lock(tmp_path, "s"):
        pass
    assert victim.read_text() == "a user's file"


def test_a_second_holder_of_a_lock_fails_at_once(tmp_path):
    with name_lock(tmp_path, "r"), pytest.raises(InputError, match="another process"):
        with name_lock(tmp_path, "r"):
            pass


def test_safe_names_pass_and_inside_refuses_escapes(tmp_path):
    for ok in ("default", "r", "fig4a_seed-3", "a.b", "loss=0.5", "_x"):
        assert safe_name(ok, "name") == ok
    (tmp_path / "sub").mkdir()
    assert inside(tmp_path, "sub", "f.onnx") == (tmp_path / "sub" / "f.onnx").resolve()
    for bad in ("../x", "/etc/passwd", "sub/../../x"):
        with pytest.raises(InputError, match="outside"):
            inside(tmp_path / "sub", bad)
    os.symlink(tmp_path, tmp_path / "sub" / "up")
    with pytest.raises(InputError, match="outside"):
        inside(tmp_path / "sub", "up", "x")
