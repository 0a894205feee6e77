"""The bad-input corpus: every case exits 2 with exactly one stderr line, no traceback, and
leaves every file as it was (the working folder is compared before and after)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.registry import GRADIENT
from mbmarl.artifacts.folders import name_lock

GRID = ["--env", "grid", "--agents", "2", "--max-steps", "10"]
SMALL_COLLECT = ["--episodes", "2", "--hidden", "8", "--batch-size", "4", "--learning-starts", "4"]
SMALL_OFFLINE = ["--hidden", "8", "--batch-size", "8", "--pool-size", "3", "--replicas", "3",
                 "--resn-every", "1", "--eval-episodes", "1", "--test-states", "20",
                 "--bcq-eval-episodes", "1", "--behaviors", "2"]  # fmt: skip
TINY_RUN = ["run", *GRID, "--seeds", "1", "--online-episodes", "2", "--eval-trials", "2",
            "--set", "algorithms=[random]", "--runs-dir", "runs", "--name", "r"]  # fmt: skip


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A data set, a behavior set and a run folder, made once through the CLI."""
    root = tmp_path_factory.mktemp("made")
    assert cli.main(["collect", *GRID, *SMALL_COLLECT, "--out", str(root / "data")]) == 0
    assert cli.main(["offline", "--dataset", str(root / "data"), *SMALL_OFFLINE,
                     "--out", str(root / "beh")]) == 0  # fmt: skip
    run = [*TINY_RUN[:-4], "--runs-dir", str(root / "runs"), "--name", "r"]
    assert cli.main(run) == 0
    return root


def snapshot(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns, p.is_dir())
        for p in sorted(folder.rglob("*"))
    }


def _tamper_json(path: Path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _tamper_npz(path: Path, edit):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez_compressed(path, **arrays)


def _set(d, keys, value):
    for k in keys[:-1]:
        d = d[k]
    d[keys[-1]] = value


# (id, argv, what to prepare in the working folder, a word the error line must hold)
CASES = [
    ("collect lr inf", ["collect", *GRID, *SMALL_COLLECT, "--lr", "inf", "--out", "o"], None, "lr"),
    ("collect lr nan", ["collect", *GRID, *SMALL_COLLECT, "--lr", "nan", "--out", "o"], None, "lr"),
    ("collect seed 2**70", ["collect", *GRID, "--seed", str(2**70), "--out", "o"], None, "seed"),
    ("collect huge", ["collect", *GRID, "--episodes", str(10**9), "--out", "o"], None, "memory"),
    ("collect under a file", ["collect", *GRID, "--out", "afile/sub"], "file", "is a file"),
    ("max_steps > int32", ["collect", "--env", "grid", "--max-steps", str(2**40), "--out", "o"],
     None, "max_steps"),
    ("offline lr inf", ["offline", "--dataset", "data", "--lr", "inf", "--out", "o"], "data", "lr"),
    ("offline noise inf", ["offline", "--dataset", "data", "--noise-scale", "inf", "--out", "o"],
     "data", "noise_scale"),
    ("actions out of range", ["offline", "--dataset", "data", "--out", "o"], "actions99",
     "actions"),
    ("obs_scale zeros", ["offline", "--dataset", "data", "--out", "o"], "scale0", "obs_scale"),
    ("obs_scale length", ["offline", "--dataset", "data", "--out", "o"], "scale_len", "obs_scale"),
    ("broken next_obs chain", ["offline", "--dataset", "data", "--out", "o"], "chain", "chain"),
    ("decompression bomb", ["offline", "--dataset", "data", "--out", "o"], "bomb", "declared"),
    ("metadata is a folder", ["offline", "--dataset", "data", "--out", "o"], "meta_dir",
     "unreadable"),
    ("env_spec malformed", ["offline", "--dataset", "data", "--out", "o"], "spec_bad", "agents"),
    ("behaviors without tau", ["behaviors", "plot", "beh"], "no_tau", "tau"),
    ("behaviors NaN", ["behaviors", "plot", "beh"], "beh_nan", "NaN"),
    ("behaviors do not fit", ["behaviors", "plot", "beh"], "beh_misfit", "fit"),
    ("behaviors huge states", ["behaviors", "plot", "beh", "--states", str(10**12)], "beh",
     "memory"),
    ("evaluate comm loss 5", ["evaluate", "runs/r"], "run_loss", "loss"),
    ("evaluate interval 0", ["evaluate", "runs/r"], "run_interval", "switch_interval"),
    ("evaluate unknown algorithm", ["evaluate", "runs/r"], "run_algo", "unknown algorithm"),
    ("evaluate malformed config", ["evaluate", "runs/r"], "run_json", "malformed"),
    ("evaluate huge trials", ["evaluate", "runs/r", "--trials", str(10**12)], "run", "memory"),
    ("run empty value", ["run", "--set", "selector.switch_interval="], None, "needs a value"),
    ("run yaml null", ["run", "--config", "c.yaml"], "yaml_null", "seeds"),
    ("run json null", ["run", "--config", "c.json"], "json_null", "seeds"),
    ("run seed 2**70", ["run", "--seed", str(2**70)], None, "seed"),
    ("run too many agents", ["run", "--agents", "100000"], None, "memory"),
    ("run too many seeds", ["run", "--seeds", str(10**9)], None, "memory"),
    ("run lr inf", ["run", "--set", "maac.actor_lr=.inf"], None, "finite"),
    ("run same name at once", TINY_RUN, "locked", "another process"),
    ("field generate over a file", ["field", "generate", "--out", "afile"], "file", "exists"),
    ("baseline needs concentration", ["baseline", GRADIENT, "--env", "grid"], None,
     "concentration"),
]  # fmt: skip


def _prepare(kind, made: Path, cwd: Path):
    if kind is None:
        return
    if kind == "file":
        (cwd / "afile").write_text("precious")
        return
    if kind in ("yaml_null", "json_null"):
        name = "c.yaml" if kind == "yaml_null" else "c.json"
        (cwd / name).write_text("seeds:\n" if kind == "yaml_null" else '{"seeds": null}')
        return
    data, beh, run = cwd / "data", cwd / "beh", cwd / "runs" / "r"
    shutil.copytree(made / "data", data)
    shutil.copytree(made / "beh", beh)
    shutil.copytree(made / "runs" / "r", run)
    edits = {
        "actions99": lambda: _tamper_npz(data / "transitions.npz",
                                         lambda a: a["actions"].__setitem__(0, 99)),
        "scale0": lambda: _tamper_json(data / "metadata.json",
                                       lambda m: m.update(obs_scale=[0, 0, 0])),
        "scale_len": lambda: _tamper_json(data / "metadata.json",
                                          lambda m: m.update(obs_scale=[1, 1])),
        "bomb": lambda: _tamper_npz(data / "transitions.npz",
                                    lambda a: a.update(padding=np.zeros(50_000_000, np.uint8))),
        "chain": lambda: _tamper_npz(data / "transitions.npz",
                                     lambda a: a["next_obs"].__setitem__(0, a["next_obs"][0] + 1)),
        "meta_dir": lambda: ((data / "metadata.json").unlink(), (data / "metadata.json").mkdir()),
        "spec_bad": lambda: _tamper_json(data / "metadata.json",
                                         lambda m: m["env_spec"].update(agents="x")),
        "no_tau": lambda: _tamper_json(beh / "behaviors.json", lambda m: m.pop("tau")),
        "beh_nan": lambda: _tamper_npz(beh / "behaviors.npz",
                                       lambda a: a["q/layers/0/w"].__setitem__(0, np.nan)),
        "beh_misfit": lambda: _tamper_json(beh / "behaviors.json",
                                           lambda m: m["env_spec"].update(env="plume")),
        "run_loss": lambda: _tamper_json(run / "config.json",
                                         lambda c: _set(c, ["run", "comm", "loss"], 5.0)),
        "run_interval": lambda: _tamper_json(
            run / "config.json", lambda c: _set(c, ["run", "selector", "switch_interval"], 0)),
        "run_algo": lambda: _tamper_json(run / "config.json",
                                         lambda c: _set(c, ["run", "algorithms"], ["magic"])),
        "run_json": lambda: (run / "config.json").write_text('{"run": '),
        "locked": lambda: None,
    }
    edits.get(kind, lambda: None)()


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_one_line_exit_2_nothing_written(case, made, tmp_path, monkeypatch, capsys):
    _, argv, kind, needle = case
    monkeypatch.chdir(tmp_path)
    _prepare(kind, made, tmp_path)
    if kind == "beh_nan":
        assert "q/layers/0/w" in np.load(tmp_path / "beh/behaviors.npz").files
    before = snapshot(tmp_path)
    if kind == "locked":
        with name_lock(tmp_path / "runs", "r"):
            rc = cli.main(argv)
        before = snapshot(tmp_path)  # the lock file is the holder's, not the run's
    else:
        rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("mbmarl: error:"), err
    assert needle in err[0], err[0]
    assert snapshot(tmp_path) == before


def test_relative_paths_work_for_export(made, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(made / "data", tmp_path / "data")
    rc = cli.main(["export", "minari", "--dataset", "data/", "--out", "minari_root/", "--json"])
    assert rc == 0, capsys.readouterr().err
    assert (tmp_path / "minari_root/mbmarl/grid-dqn-v0").is_dir()


def test_a_users_part_folder_is_never_deleted(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "o.part").mkdir()
    (tmp_path / "o.part/mine.txt").write_text("keep me")
    assert cli.main(["collect", *GRID, *SMALL_COLLECT, "--out", "o"]) == 0
    assert (tmp_path / "o.part/mine.txt").read_text() == "keep me"
    assert (tmp_path / "o/transitions.npz").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.part-")]


def test_json_output_is_strict(capsys):
    from mbmarl.cli.common import emit

    class Args:
        json = True

    emit(Args(), {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float32(2)}, print)
    assert json.loads(capsys.readouterr().out) == {"a": None, "b": [1.0, None], "c": 2.0}


def test_gradient_only_and_random_only_runs_need_no_training(made, tmp_path, capsys):
    run = [*TINY_RUN[:-4], "--runs-dir", str(tmp_path), "--name", "g", "--json"]
    rc = cli.main([*run, "--env", "plume", "--agents", "2", "--set", "algorithms=[gradient]"])
    assert rc == 0, capsys.readouterr().err
    assert set(json.loads(capsys.readouterr().out)["algorithms"]) == {GRADIENT}
