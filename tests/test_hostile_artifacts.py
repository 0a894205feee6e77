"""Hostile artifacts: a tampered data set, behavior set or metadata JSON is refused in one line
before it is used (exit 2, no traceback, nothing written or deleted); an empty ``--only`` and
an unsafe cell key are refused. (A damaged reproduction cell is rerun, not fatal: in
``test_reproduce.py``, beside the smoke cells it damages.)"""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hostile import one_error_line, snapshot

from mbmarl import cli
from mbmarl.reproduce import cells as cells_mod
from mbmarl.settings import bounded, limits

GRID = ["--env", "grid", "--agents", "2", "--max-steps", "10"]
SMALL_COLLECT = ["--episodes", "2", "--hidden", "8", "--batch-size", "4", "--learning-starts", "4"]
SMALL_OFFLINE = ["--hidden", "8", "--batch-size", "8", "--pool-size", "3", "--replicas", "3",
                 "--resn-every", "1", "--eval-episodes", "1", "--test-states", "20",
                 "--bcq-eval-episodes", "1", "--behaviors", "2"]  # fmt: skip
DEEP = 100_000


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A data set and a behavior set, made once through the CLI."""
    root = tmp_path_factory.mktemp("made")
    assert cli.main(["collect", *GRID, *SMALL_COLLECT, "--out", str(root / "data")]) == 0
    assert cli.main(["offline", "--dataset", str(root / "data"), *SMALL_OFFLINE,
                     "--out", str(root / "beh")]) == 0  # fmt: skip
    return root




def _npz(path: Path, edit):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez_compressed(path, **arrays)


def _json(path: Path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _put(a: dict, key, value):
    a[key] = value


def _drop(a: dict, prefix: str):
    for k in [k for k in a if k.startswith(prefix)]:
        del a[k]


def _header_bomb(path: Path):
    """A member whose npy header declares 10**12 float64 (8 TB) in a few bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
    )
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("padding.npy", buf.getvalue())


def _meta_with(path: Path, x: str):
    """The metadata file replaced by its format and ``"x": <x>`` (raw JSON text)."""
    fmt = json.loads(path.read_text())["format"]
    path.write_text(f'{{"format": "{fmt}", "x": {x}}}')


def _deep_meta(path: Path):
    _meta_with(path, "[" * DEEP + "]" * DEEP)


def _digits_meta(path: Path):
    _meta_with(path, "9" * 5000)


def _big_meta(path: Path):
    _meta_with(path, '"' + "x" * (bounded.MAX_JSON_BYTES + 1) + '"')


D, B = "data/transitions.npz", "beh/behaviors.npz"
DM, BM = "data/metadata.json", "beh/behaviors.json"
OFFLINE = ["offline", "--dataset", "data", "--out", "o"]
PLOT = ["behaviors", "plot", "beh"]

# (id, argv, file, edit, a word the error line must hold)
CASES = [
    ("dataset 0-d actions", OFFLINE, D, lambda a: _put(a, "actions", np.array(1, np.int32)),
     "actions"),
    ("dataset 2-D episode", OFFLINE, D, lambda a: _put(a, "episode", a["episode"][:, None]),
     "episode"),
    ("dataset 1-D obs", OFFLINE, D, lambda a: _put(a, "obs", a["obs"][:, 0]), "obs"),
    ("dataset text obs", OFFLINE, D, lambda a: _put(a, "obs", a["obs"].astype(str)), "numbers"),
    ("dataset fractional actions", OFFLINE, D,
     lambda a: _put(a, "actions", a["actions"] + 0.5), "whole numbers"),
    ("dataset negative agent", OFFLINE, D, lambda a: a["agent"].__setitem__(0, -1), "agent"),
    ("dataset step beyond int32", OFFLINE, D,
     lambda a: _put(a, "step", a["step"].astype(np.int64) + 2**40), "step"),
    ("dataset flags not 0 or 1", OFFLINE, D,
     lambda a: _put(a, "terminals", a["terminals"].astype(np.int32) * 7), "terminals"),
    ("dataset episode_returns 1-D", OFFLINE, D,
     lambda a: _put(a, "episode_returns", a["episode_returns"].ravel()), "episode_returns"),
    ("dataset episode arrays disagree", OFFLINE, D,
     lambda a: _put(a, "episode_avg_reward", a["episode_avg_reward"][:1]), "disagree"),
    ("dataset episode NaN", OFFLINE, D,
     lambda a: a["episode_returns"].__setitem__((0, 0), np.nan), "NaN"),
    ("dataset header bomb", OFFLINE, D, "header_bomb", "uncompressed"),
    ("dataset fewer rows than declared", OFFLINE, DM,
     lambda m: m.update(transitions=m["transitions"] - 1), "declares"),
    ("dataset episodes 10**30", OFFLINE, DM, lambda m: m.update(episodes=10**30), "episodes"),
    ("dataset metadata 100000 deep", OFFLINE, DM, "deep", "deep"),
    ("dataset metadata 5000 digits", OFFLINE, DM, "digits", "digits"),
    ("dataset metadata too large", OFFLINE, DM, "big", "maximum"),
    ("behaviors text leaf", PLOT, B,
     lambda a: _put(a, "q/layers/0/w", a["q/layers/0/w"].astype(str)), "numbers"),
    ("behaviors missing layer", PLOT, B, lambda a: _drop(a, "q/layers/0/"), "missing"),
    ("behaviors layer without bias", PLOT, B, lambda a: _drop(a, "g/layers/0/b"), "w and b"),
    ("behaviors 0-d leaf", PLOT, B, lambda a: _put(a, "bcq/layers/0/b", np.float32(1)),
     "not a layer"),
    ("behaviors zero behaviors", PLOT, B,
     lambda a: [_put(a, k, v[:0]) for k, v in list(a.items()) if k.startswith("q/")],
     "no behaviors"),
    ("behaviors stacks disagree", PLOT, B,
     lambda a: _put(a, "q/layers/1/b", a["q/layers/1/b"][:1]), "agree"),
    ("behaviors keys clash", PLOT, B, lambda a: _put(a, "q/layers", np.zeros(2)), "clash"),
    ("behaviors no input scale", PLOT, B, lambda a: _drop(a, "g/scale"), "scale"),
    ("behaviors header bomb", PLOT, B, "header_bomb", "memory"),
    ("behaviors scores wrong count", PLOT, BM, lambda m: m.update(scores=[1.0]), "scores"),
    ("behaviors scores text", PLOT, BM, lambda m: m.update(scores=["a", "b"]), "scores"),
    ("behaviors metadata 100000 deep", PLOT, BM, "deep", "deep"),
    ("behaviors metadata 5000 digits", PLOT, BM, "digits", "digits"),
]  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_a_tampered_artifact_is_one_line(case, made, tmp_path, monkeypatch, capsys):
    _, argv, target, edit, needle = case
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(limits, "machine_memory", lambda: 16 << 30)
    shutil.copytree(made / "data", tmp_path / "data")
    shutil.copytree(made / "beh", tmp_path / "beh")
    path = tmp_path / target
    if edit == "header_bomb":
        _header_bomb(path)
    elif isinstance(edit, str):
        {"deep": _deep_meta, "digits": _digits_meta, "big": _big_meta}[edit](path)
    elif path.suffix == ".npz":
        _npz(path, edit)
    else:
        _json(path, edit)
    before = snapshot(tmp_path)
    rc = cli.main(argv)
    line = one_error_line(capsys)
    assert rc == 2, line
    assert needle in line, line
    assert len(line) < 400, line
    assert snapshot(tmp_path) == before


def test_the_untampered_artifacts_load(made):
    from mbmarl.artifacts.data import load_dataset
    from mbmarl.pipeline.behaviors import load_behaviors

    assert len(load_dataset(made / "data")) > 0
    assert load_behaviors(made / "beh").n == 2


# ---- reproduction cells ----------------------------------------------------------------------


@pytest.mark.parametrize("only", [",", " ", "", " , ,"])
def test_an_empty_only_isrefused(only, tmp_path, capsys):
    out = tmp_path / "x"
    assert cli.main(["reproduce", "--only", only, "--out", str(out)]) == 2
    assert "--only names no experiment" in one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("key", ["../evil", "a/b", ".hidden", "", "x" * 300])
def test_an_unsafe_cell_key_isrefused(key, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cells_mod.Cell, "key", property(lambda self: key))
    out = tmp_path / "x"
    assert cli.main(["reproduce", "--scale", "smoke", "--only", "fig10", "--out", str(out)]) == 2
    assert "cell key" in one_error_line(capsys)
    assert not out.exists() and list(tmp_path.iterdir()) == []
