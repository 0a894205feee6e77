"""Issue 39, group A: the files of ours, one by one. A write never goes through a link (nor
under a fixed temporary name) and a full disk names the file; a read never goes through a link
into a cell, nor opens a FIFO (it would block for ever); a Minari id never reaches through a
linked namespace, and a failed export removes the folders it made; a cell whose result holds
text where a number belongs reads as damaged (rerun), not a traceback at report time."""

from __future__ import annotations

import errno
import json
import os
import re
import signal

import numpy as np
import pytest
from test_minari_export import _synthetic

from mbmarl.adapters import minari as mm
from mbmarl.algos.registry import REINFORCE
from mbmarl.artifacts.data import load_dataset, save_dataset
from mbmarl.artifacts.folders import write_json
from mbmarl.artifacts.treeio import load_trees, save_trees
from mbmarl.pipeline.behaviors import load_behaviors
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.runner import CELL, finished_result
from mbmarl.support.errors import InputError
from mbmarl.support.npz import npz_members


@pytest.fixture(autouse=True)
def no_hang():
    """A read that blocks (a FIFO opened for reading waits for a writer) fails the test."""
    def hung(*a):
        raise TimeoutError("blocked on a read")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _victim(tmp_path):
    victim = tmp_path / "victim.npz"
    victim.write_bytes(b"years of work")
    return victim


# ---- writes ------------------------------------------------------------------------------


def test_a_write_replaces_a_link_instead_of_following_it(tmp_path):
    victim = _victim(tmp_path)
    (tmp_path / "run").mkdir()
    params = tmp_path / "run" / "params.npz"
    os.symlink(victim, params)
    os.symlink(victim, tmp_path / "run" / "params.npz.part.npz")  # the old fixed name
    save_trees(params, q={"w": np.ones(3)})
    write_json(tmp_path / "run" / "config.json", {"a": 1})
    assert victim.read_bytes() == b"years of work"
    assert not params.is_symlink() and load_trees(params, "q")[0]["w"].shape == (3,)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "config.json", "params.npz", "params.npz.part.npz"]  # no temporary file left


def _full(*a, **k):  # what a full disk raises from inside zipfile: no file name
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_names_the_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    import mbmarl.artifacts.treeio

    monkeypatch.setattr(mbmarl.artifacts.treeio.np, "savez", _full)
    with pytest.raises(InputError) as got:
        save_trees(tmp_path / "params.npz", q={"w": np.ones(3)})
    want = f"{tmp_path / 'params.npz'}: cannot be written (No space left on device)"
    assert str(got.value) == want
    assert list(tmp_path.iterdir()) == []


def test_a_failed_dataset_write_removes_the_folders_it_made(tmp_path, monkeypatch):
    import mbmarl.artifacts.data

    monkeypatch.setattr(mbmarl.artifacts.data.np, "savez_compressed", _full)
    with pytest.raises(InputError, match="transitions.npz: cannot be written"):
        save_dataset(_synthetic(), tmp_path / "a" / "b" / "data")
    assert list(tmp_path.iterdir()) == []


# ---- reads: never a FIFO, never through a link ---------------------------------------------


@pytest.fixture
def dataset(tmp_path):
    return save_dataset(_synthetic(), tmp_path / "data")


@pytest.mark.parametrize("member", ["transitions.npz", "metadata.json"])
@pytest.mark.parametrize("special", ["a FIFO", "a symbolic link"])
def test_a_dataset_member_that_is_not_a_regular_file_is_not_read(dataset, tmp_path, member,
                                                                 special):
    path = dataset / member
    path.unlink()
    if special == "a FIFO":
        os.mkfifo(path)
    else:
        os.symlink(_victim(tmp_path), path)
    with pytest.raises(InputError, match=re.escape(f"{path}: unreadable ({special}")):
        load_dataset(dataset)


@pytest.mark.parametrize("member", ["behaviors.npz", "behaviors.json"])
def test_a_behavior_set_member_that_is_a_fifo_is_not_read(tmp_path, member):
    folder = tmp_path / "behaviors"
    folder.mkdir()
    (folder / "behaviors.json").write_text(json.dumps({"format": "mbmarl.behaviors"}))
    (folder / "behaviors.npz").write_bytes(b"")
    (folder / member).unlink()
    os.mkfifo(folder / member)
    with pytest.raises(InputError, match="unreadable \\(a FIFO, not a regular file\\)"):
        load_behaviors(folder)


def test_an_npz_that_is_a_fifo_is_not_opened_for_its_members(tmp_path):
    os.mkfifo(tmp_path / "f.npz")
    with pytest.raises(ValueError, match="FIFO"):
        npz_members(tmp_path / "f.npz")


# ---- reproduction cells ------------------------------------------------------------------

CELL_ = Cell("run", {"env": "grid", "algorithms": [REINFORCE]}, 0)
ROW = {"trials": 2, "successes": 1, "success_rate": 0.5, "agent_success_rate": 0.5,
       "mean_steps": 3.0, "median_steps": 3.0, "avg_reward": 0.1, "revisit_fraction": 0.0,
       "censored_steps": 6.0, "first_censored_steps": 6.5, "survival": [1.0, 0.5],
       "explore": None}


def _cell(path, **row):
    result = {"summary": {"name": "cell"},
              "algorithms": {REINFORCE: {"final_avg_reward": 0.1, "curve": [0.1, 0.2],
                                           "success_curve": [False, True], **ROW, **row}}}
    path.write_text(json.dumps({"format": CELL, "cell": CELL_.to_dict(), "result": result}))
    return path


def test_a_sound_cell_reads_as_done(tmp_path):
    assert finished_result(_cell(tmp_path / "c.json"), CELL_, print) is not None


@pytest.mark.parametrize("row", [{"first_censored_steps": "high"}, {"trials": "2"},
                                 {"survival": ["high"]}, {"survival": [[1.0]]},
                                 {"explore": {**ROW, "success_rate": "high"}},
                                 {"milestones": {"2": {**ROW, "mean_steps": [3.0]}}}])
def test_a_cell_with_text_where_a_number_belongs_reads_as_damaged(tmp_path, row):
    logged = []
    assert finished_result(_cell(tmp_path / "c.json", **row), CELL_, logged.append) is None
    assert len(logged) == 1 and "damaged" in logged[0] and "rerunning" in logged[0], logged


def test_a_cell_that_is_a_link_is_not_read(tmp_path):
    elsewhere = _cell(tmp_path / "elsewhere.json")  # a sound cell's words, but not ours
    (tmp_path / "cells").mkdir()
    link = tmp_path / "cells" / "c.json"
    os.symlink(elsewhere, link)
    logged = []
    assert finished_result(link, CELL_, logged.append) is None
    assert "symbolic link" in logged[0] and "rerunning" in logged[0], logged


def test_a_cell_that_is_a_fifo_is_one_line(tmp_path):
    os.mkfifo(tmp_path / "c.json")
    with pytest.raises(InputError, match="must be a file"):
        finished_result(tmp_path / "c.json", CELL_, print)


# ---- Minari -------------------------------------------------------------------------------


def test_an_id_through_a_linked_namespace_is_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "root").mkdir()
    os.symlink(elsewhere, tmp_path / "root" / "ns")
    with pytest.raises(InputError, match="ns: is a symbolic link"):
        mm.export_minari(_synthetic(), tmp_path / "root", "ns/x-v0")
    assert list(elsewhere.iterdir()) == []
    assert sorted(p.name for p in (tmp_path / "root").iterdir()) == ["ns"]
    with pytest.raises(InputError, match="ns: is a symbolic link"):
        mm.import_minari("ns/x-v0", tmp_path / "root")


def test_a_linked_namespace_file_is_not_written_through(tmp_path):
    victim = _victim(tmp_path)
    (tmp_path / "root" / "ns").mkdir(parents=True)
    os.symlink(victim, tmp_path / "root" / "ns" / "namespace_metadata.json")
    with pytest.raises(InputError, match="namespace_metadata.json: is a symbolic link"):
        mm.export_minari(_synthetic(), tmp_path / "root", "ns/x-v0")
    assert victim.read_bytes() == b"years of work"


def test_a_failed_export_removes_the_folders_it_made(tmp_path, monkeypatch):
    monkeypatch.setattr(mm.minari, "create_dataset_from_buffers", _full)
    with pytest.raises(InputError, match="No space left on device"):
        mm.export_minari(_synthetic(), tmp_path / "a" / "b" / "root", "ns/x-v0")
    assert list(tmp_path.iterdir()) == []


def test_a_minari_dataset_holding_a_fifo_is_not_read(tmp_path):
    root = tmp_path / "root"
    mm.export_minari(_synthetic(), root, "ns/x-v0")
    meta = root / "ns" / "x-v0" / "data" / "metadata.json"
    meta.unlink()
    os.mkfifo(meta)
    with pytest.raises(InputError, match="metadata.json: is a FIFO"):
        mm.import_minari("ns/x-v0", root)


# ---- folders of ours ----------------------------------------------------------------------


def test_a_temporary_folder_swapped_while_it_is_written_is_not_committed(tmp_path):
    from mbmarl.artifacts.folders import atomic_folder

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with pytest.raises(InputError, match="was replaced while it was written"):
        with atomic_folder(tmp_path / "out") as tmp:
            (tmp / "a.json").write_text("{}")
            os.rename(tmp, tmp_path / "moved")
            os.symlink(elsewhere, tmp)
    assert not os.path.lexists(tmp_path / "out") and list(elsewhere.iterdir()) == []


def test_a_linked_cache_entry_is_neither_shared_nor_written_through(tmp_path):
    from mbmarl.reproduce import cells

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "src").mkdir()
    os.symlink(elsewhere, tmp_path / "cache")
    with pytest.raises(InputError, match="cache: is a symbolic link"):
        cells._store(tmp_path / "cache", "k", tmp_path / "src")
    assert list(elsewhere.iterdir()) == []
    (tmp_path / "shared").mkdir()
    os.symlink(elsewhere, tmp_path / "shared" / "k")
    assert not cells._link_cached(tmp_path / "shared", "k", tmp_path / "run" / "dataset")
