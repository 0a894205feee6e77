"""A study's cell cut off mid-way (the end of a session kills its process) continues where it
was on the next run: its folder is kept under the cache, training resumes from its checkpoint,
and the curves and evaluations finished before the cut are read back, not flown again; the
result is the one an uncut run gives."""

from __future__ import annotations

import pytest

from mbmarl.pipeline import phases
from mbmarl.reproduce.cells import Cell, run_cell
from mbmarl.reproduce.scales import SCALES, config
from mbmarl.support.names import RANDOM, REINFORCE


class Cut(BaseException):
    """What the kill does: the process stops between two lines of work."""


def _cell() -> Cell:
    return Cell("run", config(SCALES["smoke"], env="grid", algorithms=[REINFORCE, RANDOM],
                              eval_trials=2, online_episodes=4), 7)


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def uncut(tmp_path_factory):
    return run_cell(_cell(), tmp_path_factory.mktemp("uncut"), log=_quiet)


def test_a_cell_cut_during_its_evaluation_continues_to_the_same_result(uncut, tmp_path,
                                                                       monkeypatch):
    def cut(line):
        if str(line).startswith("evaluate "):  # the first controller's rows are made
            raise Cut

    with pytest.raises(Cut):
        run_cell(_cell(), tmp_path, log=cut)
    left = tmp_path / "partial" / _cell().key
    assert (left / "run" / "checkpoints").is_dir()
    flown = []
    real = phases.episodes_of
    monkeypatch.setattr(phases, "episodes_of",
                        lambda *a, **k: flown.append(a[4]) or real(*a, **k))
    again = run_cell(_cell(), tmp_path, log=_quiet)
    assert again == uncut
    assert flown == ["evaluate"]  # the random walk's curve and one evaluation were kept
    assert not left.exists()  # a finished cell leaves no partial folder


def test_a_damaged_kept_evaluation_is_flown_again(uncut, tmp_path):
    with pytest.raises(Cut):
        run_cell(_cell(), tmp_path, log=lambda line: (_ for _ in ()).throw(Cut)
                 if str(line).startswith("evaluate ") else None)
    kept = list((tmp_path / "partial" / _cell().key / "run" / "checkpoints").glob("*.eval.json"))
    assert len(kept) == 1
    kept[0].write_text('[{"seed": 7, "trials": 2, "successes": 99}')  # cut mid-write by hand
    assert run_cell(_cell(), tmp_path, log=_quiet) == uncut
