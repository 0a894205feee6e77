"""Field families (``mbmarl field family``): drawn knobs, a held-out split outside the train
ranges, determinism, the folder round trip, and bad input as one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.fields.family import (
    HELDOUT_RANGES,
    KNOBS,
    TRAIN_RANGES,
    FamilySpec,
    as_cloud,
    draw_family,
    load_family,
    save_family,
)
from mbmarl.fields.synth import PlumeConfig
from mbmarl.support.errors import InputError

# a small, short plume (about a tenth of a second each) with the generator's physics
BASE = PlumeConfig(extent=(40.0, 40.0, 6.0), source=(8.0, 20.0, 2.0), spacing=2.0, duration=240.0,
                   average_window=40.0, average_snapshots=4)


def _spec(**kw):
    return FamilySpec(**{"train": 4, "heldout": 3, "seed": 5, "base": BASE, **kw})


@pytest.fixture(scope="module")
def family():
    return draw_family(_spec())


def test_held_out_fields_lie_outside_the_train_ranges_on_every_held_out_knob(family):
    fields, records = family
    assert [len(fields["train"]), len(fields["heldout"])] == [4, 3]
    for r in records:
        for name, value in r["knobs"].items():
            lo, hi = TRAIN_RANGES[name]
            inside = lo <= value <= hi
            if r["split"] == "heldout" and name in HELDOUT_RANGES:
                hlo, hhi = HELDOUT_RANGES[name]
                assert not inside and hlo <= value <= hhi, (name, value)
            else:
                assert inside, (r["split"], name, value)
        assert isinstance(r["knobs"]["n_eddies"], int)
    # the knobs are drawn, not copied: the releases differ from field to field
    assert len({tuple(r["release"]) for r in records}) == len(records)


def test_a_family_is_deterministic_for_its_seed(family):
    _, records = family
    again = draw_family(_spec())[1]
    other = draw_family(_spec(seed=6, train=1, heldout=1))[1]
    assert [r["digest"] for r in again] == [r["digest"] for r in records]
    assert other[0]["digest"] != records[0]["digest"]


def test_a_family_folder_round_trips_and_refuses_a_tampered_field(tmp_path):
    out = tmp_path / "fam"
    meta = save_family(_spec(train=2, heldout=1), out)
    got, train = load_family(out, "train")
    assert got == json.loads((out / "family.json").read_text()) == json.loads(json.dumps(meta))
    assert [f.digest for f in train] == [r["digest"] for r in meta["fields"][:2]]
    assert len(load_family(out, "heldout")[1]) == 1 and len(load_family(out)[1]) == 3
    with pytest.raises(InputError, match="already exists|exists and is not empty"):
        save_family(_spec(train=2, heldout=1), out)
    data = dict(np.load(out / "train/field_001.npz", allow_pickle=False))
    data["c"] = data["c"][::-1].copy()
    np.savez(out / "train/field_001.npz", **data)
    with pytest.raises(InputError, match="does not match its digest"):
        load_family(out, "train")


def test_a_cloud_keeps_a_fraction_of_the_points_the_maximum_and_the_box(family):
    fld = family[0]["train"][0]
    cloud = as_cloud(fld, 0.5, np.random.default_rng(0))
    assert 0.45 < cloud.n / fld.n < 0.55
    assert cloud.max_concentration == fld.max_concentration
    np.testing.assert_allclose(cloud.bounds(), fld.bounds())
    assert not np.isin(cloud.points[:, 0], fld.points[:, 0]).all()  # moved off the grid


@pytest.mark.parametrize("kw, message", [
    ({"train": 0}, "at least one train field"),
    ({"heldout": 0}, "at least one heldout field"),
    ({"heldout_ranges": {}}, "names no knob"),
    ({"heldout_ranges": {"current": (0.1, 0.2)}}, "overlaps the train range"),
    ({"train_ranges": {**TRAIN_RANGES, "current": (0.2, 0.1)}}, "inverted"),
    ({"train_ranges": {**TRAIN_RANGES, "n_eddies": (3.2, 3.8)}}, "no whole number"),
    ({"train_ranges": {**TRAIN_RANGES, "current": (0.1, float("nan"))}}, "not finite"),
    ({"train_ranges": {**TRAIN_RANGES, "source_x": (0.5, 1.5)}}, "fraction of the box"),
    ({"heldout_ranges": {"wind": (1, 2)}}, "unknown knob"),
    ({"cloud": float("nan")}, "cloud must be"),
])
def test_an_impossible_family_is_refused_before_any_work(kw, message, tmp_path):
    with pytest.raises(InputError, match=message):
        save_family(_spec(**kw), tmp_path / "f")
    assert not list(tmp_path.iterdir())


def test_a_family_too_large_for_the_disk_is_refused_after_its_first_field(tmp_path,
                                                                         monkeypatch):
    """Fields are written as they are drawn; the first one's size times the count is checked
    against the free disk, and the refused family leaves nothing behind."""
    import shutil
    from collections import namedtuple

    drawn = []
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda _: usage(10**6, 0, 10_000))
    with pytest.raises(InputError, match="a family of 7 fields needs about .* of disk"):
        save_family(_spec(), tmp_path / "f", progress=lambda i, n: drawn.append(i))
    assert drawn == [1] and not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv, message", [
    (["--n", "0"], "at least one train field"),
    (["--range", "current=0.3,0.1"], "inverted"),
    (["--range", "current="], "two numbers"),
    (["--range", "current"], "knob=lo,hi"),
    (["--heldout-range", "current_heading=0,0.5"], "overlaps"),
    (["--cloud", "2"], "cloud must be"),
])
def test_cli_bad_families_are_one_line_exit_2_and_write_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "fam"
    assert cli.main(["field", "family", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_cli_writes_a_family_that_loads(tmp_path, capsys):
    out = tmp_path / "fam"
    assert cli.main(["field", "family", "--out", str(out), "--n", "1", "--heldout", "1",
                     "--range", "current=0.1,0.11", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["train_ranges"]["current"] == [0.1, 0.11] and set(got["train_ranges"]) == set(KNOBS)
    meta, fields = load_family(out)
    assert [r["split"] for r in meta["fields"]] == ["train", "heldout"] and len(fields) == 2
