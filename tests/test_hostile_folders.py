"""Nothing resumable is ever lost and --overwrite deletes only what is ours: a failed or
interrupted resume leaves its partial folder as it was; --overwrite refuses a folder that is not
an artifact of the same kind (the run an export reads from, a seed folder, a user's folder);
links and full disks are one line, with no temporary folder left behind."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.artifacts.folders import MARK, partial_folders
from mbmarl.pipeline.checkpoint import CRASH_VAR

RUN = [
    "run", "--env", "grid", "--agents", "2", "--max-steps", "10", "--seeds", "1",
    "--collect-episodes", "2", "--online-episodes", "4", "--eval-trials", "2",
    "--set", "chunk=1", "--set", "checkpoint_every=2",
    "--set", "collect.hidden=[8]", "--set", "collect.batch_size=4",
    "--set", "collect.learning_starts=4", "--set", "offline.bcq.hidden=[8]",
    "--set", "offline.pool_size=3", "--set", "offline.replicas=3", "--set", "offline.resn_every=1",
    "--set", "offline.eval_episodes=1", "--set", "offline.test_states=20",
    "--set", "offline.bcq_eval_episodes=1", "--set", "offline.bcq.batch_size=8",
    "--set", "offline.behaviors=2", "--set", "selector.hidden=[8]",
    "--set", "selector.batch_size=4", "--set", "algorithms=[mbmarl]", "--set", "eval_epsilon=0",
]  # fmt: skip


def tree(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


def one_error_line(capsys) -> str:
    """Progress lines may come first; the error is one line, the last, with no traceback."""
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("mbmarl: error:")]
    assert len(errors) == 1 and err[-1] == errors[0], err
    assert not any("Traceback" in line for line in err)
    return errors[0]


def _crash(runs, name: str) -> None:
    """A run killed with SIGKILL after 2 of its 4 online episodes: its partial folder stays."""
    env = {**os.environ, CRASH_VAR: "mbmarl:2"}
    cmd = [sys.executable, "-m", "mbmarl.cli", *RUN, "--runs-dir", str(runs), "--name", name]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == -9, proc.stderr


@pytest.fixture(scope="module")
def crashed(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    _crash(runs, "cut")
    (left,) = partial_folders(runs / "cut")
    return runs, left


def _restoring(left):
    """Edit the partial folder for one case, then put it back as it was."""
    saved = tree(left)

    def restore():
        for rel, content in saved.items():
            if content is not None:
                (left / rel).write_bytes(content)

    return saved, restore


@pytest.mark.parametrize("damage", ["truncated checkpoint", "tampered data set"])
def test_a_failed_resume_leaves_the_partial_folder_as_it_was(crashed, capsys, damage):
    runs, left = crashed
    saved, restore = _restoring(left)
    if damage == "truncated checkpoint":
        ck = left / "checkpoints" / "mbmarl.npz"
        ck.write_bytes(ck.read_bytes()[:100])
    else:
        (data,) = (left / "seed_0" / "dataset").glob("*.npz")
        with np.load(data) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["actions"] = arrays["actions"] + 1000  # beyond the action count
        np.savez_compressed(data, **arrays)
    damaged = tree(left)
    try:
        capsys.readouterr()
        rc = cli.main(["run", "--resume", "cut", "--runs-dir", str(runs)])
        assert rc == 2
        assert "kept as it was" in one_error_line(capsys)
        assert partial_folders(runs / "cut") == [left]
        assert tree(left) == damaged  # nothing removed, nothing half-written
        assert not (runs / "cut").exists()
    finally:
        restore()
    assert tree(left) == saved


def test_an_interrupted_resume_keeps_its_partial_folder_then_resumes(crashed, capsys):
    runs, left = crashed
    before = set(tree(left))
    cmd = [sys.executable, "-m", "mbmarl.cli", "run", "--resume", "cut", "--runs-dir", str(runs)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen = ""
    deadline = time.time() + 300
    while "resuming" not in seen and time.time() < deadline:
        seen += proc.stderr.readline()
    assert "resuming" in seen, seen
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err
    assert partial_folders(runs / "cut") == [left] and (left / MARK).is_file()
    assert before <= set(tree(left))  # as it was, or further along
    assert not (runs / "cut").exists()

    capsys.readouterr()
    assert cli.main(["run", "--resume", "cut", "--runs-dir", str(runs)]) == 0
    assert not partial_folders(runs / "cut") and (runs / "cut" / "summary.json").is_file()


@pytest.fixture(scope="module")
def finished(crashed):
    """The same run, resumed to the end (a complete run folder to export from)."""
    runs, left = crashed
    if partial_folders(runs / "cut"):
        assert cli.main(["run", "--resume", "cut", "--runs-dir", str(runs)]) == 0
    return runs / "cut"


@pytest.mark.parametrize("target", ["the run itself", "its seed folder", "a user's folder"])
def test_export_overwrite_never_deletes_what_is_not_a_bundle(finished, tmp_path, capsys, target):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep me")
    out = {"the run itself": finished, "its seed folder": finished / "seed_0",
           "a user's folder": user}[target]
    before_run, before_user = tree(finished), tree(user)
    capsys.readouterr()
    rc = cli.main(["export", "onnx", str(finished), "--out", str(out), "--overwrite"])
    assert rc == 2
    assert "--overwrite refused" in one_error_line(capsys)
    assert tree(finished) == before_run and tree(user) == before_user
    assert not list(out.parent.glob(f".{out.name}.part-*"))


def test_export_overwrite_replaces_a_bundle(finished, tmp_path, capsys):
    out = tmp_path / "bundle"
    assert cli.main(["export", "onnx", str(finished), "--out", str(out)]) == 0
    (out / "stale.txt").write_text("from before")
    assert cli.main(["export", "onnx", str(finished), "--out", str(out), "--overwrite"]) == 0
    assert (out / "bundle.json").is_file() and not (out / "stale.txt").exists()


def test_run_overwrite_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "thesis.tex").write_text("years of work")
    rc = cli.main([*RUN, "--runs-dir", str(tmp_path), "--name", "r", "--overwrite"])
    assert rc == 2 and "--overwrite refused" in one_error_line(capsys)
    assert (tmp_path / "r" / "thesis.tex").read_text() == "years of work"
    assert not partial_folders(tmp_path / "r")


def test_an_output_that_is_a_link_is_one_line(tmp_path, capsys):
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "link")
    rc = cli.main(["collect", "--env", "grid", "--agents", "2", "--max-steps", "5",
                   "--episodes", "1", "--out", str(tmp_path / "link")])  # fmt: skip
    assert rc == 2 and "symbolic link" in one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]
    assert not any((tmp_path / "real").iterdir())


def test_a_full_disk_is_one_line_and_leaves_no_partial_folder(tmp_path, capsys, monkeypatch):
    import mbmarl.artifacts.data

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(mbmarl.artifacts.data.np, "savez_compressed", full)
    monkeypatch.setattr(mbmarl.artifacts.data.np, "savez", full)
    out = tmp_path / "data"
    # the settings test_bad_input's and test_hostile_artifacts' data sets are made with: the
    # collection's compiled program is shared through the compile cache
    rc = cli.main(["collect", "--env", "grid", "--agents", "2", "--max-steps", "10",
                   "--episodes", "2", "--hidden", "8", "--batch-size", "4",
                   "--learning-starts", "4", "--out", str(out)])  # fmt: skip
    assert rc == 2 and "No space left on device" in one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []
