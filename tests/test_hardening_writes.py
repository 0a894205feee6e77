"""Issue 39, group A: a resume writes nothing outside its partial folder and keeps what it says.

A link or a special file planted inside a partial run folder (the ``.part.npz`` name the
checkpoints once used, ``checkpoints/``, ``seed_0/``, ``metrics/``) is refused before anything
is written; a checkpoint is replaced only by a finite, newer one, and the checkpoints stay
until the run folder is complete (an interrupt during the evaluation loses no training); a
tampered checkpoint (its episode count, its metrics, NaN) is one line. All in this process: the
partial folder is made once (a run stopped after 2 of its 4 online episodes, as SIGKILL leaves
it) and copied per case."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from hostile import snapshot

from mbmarl import cli
from mbmarl.algos.registry import REINFORCE
from mbmarl.artifacts.folders import MARK, partial_folders
from mbmarl.pipeline import checkpoint, phases
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.job import execute
from mbmarl.pipeline.run_config import RunConfig
from mbmarl.support.errors import InputError

CFG = {"name": "cut", "env": "grid", "agents": 2, "max_steps": 10, "seeds": 1,
       "online_episodes": 4, "eval_trials": 2, "chunk": 1, "checkpoint_every": 2,
       "algorithms": [REINFORCE], "eval_epsilon": 0, REINFORCE: {"hidden": 4}}
CK = "checkpoints/reinforce.npz"


class Killed(BaseException):
    """What SIGKILL does to a run, in this process: it stops, its partial folder stays."""


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    left = runs / ".cut.part-made"
    left.mkdir()
    (left / MARK).touch()
    (runs / ".cut.lock").touch()  # what the killed run held
    cfg = RunConfig.from_dict(CFG)
    save = checkpoint.save

    def save_then_die(path, name, carries, parts, done):
        save(path, name, carries, parts, done)
        if done == 2:
            raise Killed

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(checkpoint, "save", save_then_die)
        with pytest.raises(Killed):
            execute(cfg, cfg.chosen(), RunFolder(left), lambda m: None)
    assert _done(left) == 2
    return runs


@pytest.fixture
def runs(made, tmp_path):
    out = tmp_path / "runs"
    shutil.copytree(made, out, symlinks=True)
    return out


def _left(runs):
    return runs / ".cut.part-made"


def _done(left) -> int:
    with np.load(left / CK) as z:
        return int(z["done"])


def _resume(runs):
    return cli.main(["run", "--resume", "cut", "--runs-dir", str(runs)])


def _error(capsys) -> str:
    """Progress lines may come first; the error is one line, the last, with no traceback."""
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("mbmarl: error:")]
    assert len(errors) == 1 and err[-1] == errors[0], err
    assert not any("Traceback" in line for line in err)
    return errors[0]


def _victim(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious.npz").write_bytes(b"years of work")
    return victim


def _part_npz_link(left, victim):  # the fixed name the checkpoints were written under
    os.symlink(victim / "precious.npz", left / "checkpoints" / "reinforce.npz.part.npz")


def _checkpoints_link(left, victim):
    shutil.move(left / CK, victim / "reinforce.npz")
    shutil.rmtree(left / "checkpoints")
    os.symlink(victim, left / "checkpoints")


def _seed_link(left, victim):
    os.symlink(victim, left / "seed_0")


def _metrics_link(left, victim):
    os.symlink(victim, left / "metrics")


def _params_link(left, victim):
    (left / "seed_0").mkdir()
    os.symlink(victim / "precious.npz", left / "seed_0" / "params.npz")


def _fifo(left, victim):
    os.mkfifo(left / "checkpoints" / "reinforce.npz.part.npz")


PLANTED = {"a link at the old .part.npz name": _part_npz_link,
           "checkpoints/ a link": _checkpoints_link, "seed_0/ a link": _seed_link,
           "metrics/ a link": _metrics_link, "params.npz a link": _params_link,
           "a FIFO": _fifo}


@pytest.mark.parametrize("plant", list(PLANTED))
def test_a_link_or_fifo_in_a_partial_folder_is_refused_before_any_write(runs, tmp_path, capsys,
                                                                        plant):
    victim = _victim(tmp_path)
    PLANTED[plant](_left(runs), victim)
    before, outside = snapshot(runs), snapshot(victim)
    capsys.readouterr()
    assert _resume(runs) == 2
    line = _error(capsys)
    assert "kept as it was" in line and ("symbolic link" in line or "FIFO" in line), line
    assert snapshot(runs) == before and snapshot(victim) == outside
    assert (victim / "precious.npz").read_bytes() == b"years of work"
    assert not (runs / "cut").exists()


def test_a_partial_folder_that_is_a_link_is_not_resumed(runs, tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    shutil.move(_left(runs), elsewhere)
    os.symlink(elsewhere, _left(runs))
    before = snapshot(elsewhere)
    capsys.readouterr()
    assert _resume(runs) == 2
    assert "no interrupted run" in _error(capsys)
    assert snapshot(elsewhere) == before


def test_a_diverging_resume_keeps_the_last_finite_checkpoint(runs, capsys):
    left = _left(runs)
    config = json.loads((left / "config.json").read_text())
    config["run"][REINFORCE]["lr"] = 1e38  # what a bad edit (or bad luck) does to training
    (left / "config.json").write_text(json.dumps(config))
    kept = (left / CK).read_bytes()
    capsys.readouterr()
    assert _resume(runs) == 2
    line = _error(capsys)
    assert "diverged" in line and "kept as it was" in line
    assert (left / CK).read_bytes() == kept and _done(left) == 2


def test_an_interrupt_during_the_evaluation_keeps_the_checkpoints(runs, capsys, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(phases, "evaluate", interrupted)
    assert _resume(runs) == 130
    left = _left(runs)
    assert partial_folders(runs / "cut") == [left] and _done(left) == 4  # all 4 episodes kept

    class Stop(Exception):
        pass

    def stop(*a, **k):  # the next resume starts where this one stopped: no episode again
        raise Stop

    monkeypatch.setattr(phases, "evaluate", stop)
    capsys.readouterr()
    with pytest.raises(Stop):
        cli.main(["run", "--resume", "cut", "--runs-dir", str(runs)])
    assert "resuming after episode 4" in capsys.readouterr().err


@pytest.mark.slow  # the evaluation and figures compile: tens of seconds here
def test_a_completed_resume_removes_the_checkpoints_only_then(runs, capsys):
    assert _resume(runs) == 0
    assert not partial_folders(runs / "cut") and (runs / "cut" / "summary.json").is_file()
    assert not (runs / "cut" / "checkpoints").exists()


def _tamper(edit):
    def apply(left):
        with np.load(left / CK) as z:
            arrays = {k: z[k] for k in z.files}
        edit(arrays)
        np.savez(left / CK, **arrays)

    return apply


def _nan(arrays):
    k = next(k for k, v in arrays.items() if k.startswith("carry_") and v.dtype.kind == "f"
             and v.size > 1)
    arrays[k] = np.full_like(arrays[k], np.nan)


def _metric(arrays):
    k = next(k for k in arrays if k.startswith("metric_"))
    arrays[k] = arrays[k][:, :1]


TAMPERED = {
    "done=[1, 2]": _tamper(lambda a: a.update(done=np.array([1, 2]))),
    "done=-2": _tamper(lambda a: a.update(done=np.array(-2))),
    "done=999": _tamper(lambda a: a.update(done=np.array(999))),
    "done=2.0": _tamper(lambda a: a.update(done=np.array(2.0))),
    "no done": _tamper(lambda a: a.pop("done")),
    "a metric of 1 episode": _tamper(_metric),
    "a metric missing": _tamper(lambda a: a.pop(next(k for k in a if k.startswith("metric_")))),
    "a metric more": _tamper(lambda a: a.update(metric_extra=np.zeros((1, 2)))),
    "NaN parameters": _tamper(_nan),
    "text": _tamper(lambda a: a.update(done=np.array("2"))),
}


@pytest.mark.parametrize("case", list(TAMPERED))
def test_a_tampered_checkpoint_is_one_line(runs, capsys, case):
    left = _left(runs)
    TAMPERED[case](left)
    before = snapshot(runs)
    capsys.readouterr()
    assert _resume(runs) == 2
    line = _error(capsys)
    assert str(left / CK) in line and "kept as it was" in line, line
    assert snapshot(runs) == before


def test_a_checkpoint_is_never_replaced_by_an_older_one(runs):
    left = _left(runs)
    kept = (left / CK).read_bytes()
    with pytest.raises(InputError, match="holds 2 episodes"):
        checkpoint.save(left / CK, REINFORCE, [], [{}], 2)
    assert (left / CK).read_bytes() == kept
    assert sorted(p.name for p in (left / "checkpoints").iterdir()) == ["reinforce.npz"]
