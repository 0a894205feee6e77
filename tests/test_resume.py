"""A run killed with SIGKILL in the middle of online training resumes (``mbmarl run --resume``)
and gives exactly the metrics and parameters of an uninterrupted run made in another process:
so the whole run is also deterministic across processes for every learner."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.registry import MBMARL
from mbmarl.artifacts.folders import partial_folders
from mbmarl.pipeline.checkpoint import CRASH_VAR

ARGS = [
    "run", "--env", "grid", "--agents", "2", "--max-steps", "15", "--seeds", "2",
    "--collect-episodes", "3", "--online-episodes", "6", "--eval-trials", "3",
    "--set", "chunk=1", "--set", "checkpoint_every=2",
    "--set", "collect.hidden=[8]", "--set", "collect.batch_size=4",
    "--set", "collect.learning_starts=4", "--set", "offline.bcq.hidden=[8]",
    "--set", "offline.pool_size=3", "--set", "offline.replicas=3", "--set", "offline.resn_every=1",
    "--set", "offline.eval_episodes=1", "--set", "offline.test_states=20",
    "--set", "offline.bcq_eval_episodes=1", "--set", "offline.bcq.batch_size=8",
    "--set", "offline.behaviors=2", "--set", "reinforce.hidden=8",
    "--set", "selector.hidden=[8]", "--set", "selector.batch_size=4",
    "--set", "maac.actor_hidden=[8]", "--set", "maac.critic_hidden=[8, 8]",
    "--set", "maac.learning_starts=4", "--set", "maac.batch_size=4", "--set", "maac.train_every=3",
    "--set", "algorithms=[bcq, mbmarl, maac, reinforce]",
    "--set", "eval_epsilon=0",  # greedy only: the evaluation protocol is tested in test_run
]  # fmt: skip


def _npz(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow  # three runs in subprocesses: about a minute and a half on a fresh clone
def test_sigkill_mid_online_then_resume_gives_the_uninterrupted_result(tmp_path, capsys):
    assert cli.main([*ARGS, "--runs-dir", str(tmp_path), "--name", "whole"]) == 0

    env = {**os.environ, CRASH_VAR: "mbmarl:4"}  # after 4 of 6 online episodes of MBMARL
    cmd = [sys.executable, "-m", "mbmarl.cli", *ARGS, "--runs-dir", str(tmp_path), "--name", "cut"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == -9, proc.stderr  # SIGKILL
    assert not (tmp_path / "cut").exists()
    (left,) = partial_folders(tmp_path / "cut")
    assert (left / "checkpoints/mbmarl.npz").is_file()
    assert not (left / "summary.json").exists()

    capsys.readouterr()
    assert cli.main(["run", "--resume", "cut", "--runs-dir", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "resuming after episode 4" in err and "data sets found" in err
    assert not partial_folders(tmp_path / "cut")

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for rel in ("metrics/online.jsonl", "metrics/online.csv", "metrics/eval.json"):
        assert (whole / rel).read_bytes() == (cut / rel).read_bytes(), rel
    for seed in (0, 1):
        a, b = _npz(whole / f"seed_{seed}/params.npz"), _npz(cut / f"seed_{seed}/params.npz")
        assert a.keys() == b.keys() and any(k.startswith(MBMARL) for k in a)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not (cut / "checkpoints").exists()


def test_resume_without_an_interrupted_run_is_one_line(tmp_path, capsys):
    rc = cli.main(["run", "--resume", "nothing", "--runs-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no interrupted run" in err[0]
    rc = cli.main(["run", "--resume", "x", "--seeds", "2", "--runs-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "saved config" in err[0]


def test_sigterm_cleans_up_like_ctrl_c(tmp_path):
    import signal
    import time

    cmd = [sys.executable, "-m", "mbmarl.cli", *ARGS, "--runs-dir", str(tmp_path), "--name", "t"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not partial_folders(tmp_path / "t") and time.time() < deadline:
        time.sleep(0.2)
    assert partial_folders(tmp_path / "t"), "the run never started writing"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err
    assert not partial_folders(tmp_path / "t") and not (tmp_path / "t").exists()
