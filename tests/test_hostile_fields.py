"""Hostile field files and outputs: sizes checked before anything is inflated or allocated,
outlier coordinates, non-numeric NetCDF, and outputs written through unique temporary names.

Every refused case, through ``mbmarl.cli.main``: exit 2, one ``mbmarl: error:`` line naming the
file, no traceback, nothing written or deleted."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from hostile import refused

from mbmarl import cli
from mbmarl.fields import Field, build_lookup

xr = pytest.importorskip("xarray")

SMALL_PLUME = ["--extent", "20", "20", "4", "--source", "4", "10", "1", "--duration", "200",
               "--average-window", "50"]




def _grid(n=6):
    axes = np.arange(n, dtype=float)
    pts = np.stack(np.meshgrid(axes, axes, axes, indexing="ij"), -1).reshape(-1, 3)
    conc = np.exp(-((pts - 2.0) ** 2).sum(1) / 4.0)
    return pts, conc


def _write_csv(path: Path, pts, conc) -> Path:
    rows = "".join(",".join(repr(float(v)) for v in (*p, c)) + "\n"
                   for p, c in zip(pts, conc, strict=True))
    path.write_text("x,y,z,c\n" + rows)
    return path


@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    """A valid small field plus one zero-filled member: ~1.3 MB on disk, 1.3 GB inflated."""
    path = tmp_path_factory.mktemp("bomb") / "bomb.npz"
    pts, conc = _grid()
    inflate, chunk = 1_300_000_000, bytes(1 << 22)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, arr in (("points", pts), ("c", conc)):
            with zf.open(f"{name}.npy", "w") as fh:
                np.lib.format.write_array(fh, arr)
        with zf.open("padding.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(
                fh, {"descr": "|u1", "fortran_order": False, "shape": (inflate,)})
            for start in range(0, inflate, len(chunk)):
                fh.write(chunk[: min(len(chunk), inflate - start)])
    assert path.stat().st_size < 2_000_000
    return path


@pytest.fixture
def cwd(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ---- (a) sizes before decompression / before reading whole ------------------------------------


def test_npz_that_inflates_to_gigabytes_is_refused_before_decompressing(bomb, cwd, capsys,
                                                                       monkeypatch):
    path = cwd / "bomb.npz"
    path.symlink_to(bomb)

    def no_load(*args, **kw):
        raise AssertionError("np.load called on a decompression bomb")

    monkeypatch.setattr(np, "load", no_load)
    refused(["field", "stats", "--field", "bomb.npz"], cwd, capsys, "bomb.npz",
             "bytes uncompressed", "before decompressing")


def test_npz_whose_header_declares_a_huge_array_isrefused(cwd, capsys):
    """A few bytes that np.load would answer with a 40 GB allocation (shape in the header)."""
    pts, conc = _grid()
    with zipfile.ZipFile(cwd / "liar.npz", "w") as zf:
        with zf.open("points.npy", "w") as fh:
            np.lib.format.write_array(fh, pts)
        with zf.open("c.npy", "w") as fh:
            np.lib.format.write_array_header_1_0(
                fh, {"descr": "<f8", "fortran_order": False, "shape": (5 * 10**9,)})
            fh.write(conc.tobytes())
    refused(["field", "stats", "--field", "liar.npz"], cwd, capsys, "liar.npz", "headers")


def test_csv_over_the_point_limit_isrefused(cwd, capsys, monkeypatch):
    import mbmarl.fields.io as fio

    monkeypatch.setattr(fio, "MAX_POINTS", 100)
    _write_csv(cwd / "many.csv", *_grid(5))  # 125 points
    refused(["field", "stats", "--field", "many.csv"], cwd, capsys, "many.csv",
             "more than 100 points")


def test_csv_over_the_size_limit_is_refused_before_reading(cwd, capsys, monkeypatch):
    import mbmarl.fields.io as fio

    monkeypatch.setattr(fio, "MAX_CSV_BYTES", 1000)
    _write_csv(cwd / "big.csv", *_grid(5))
    refused(["field", "stats", "--field", "big.csv"], cwd, capsys, "big.csv", "bytes")


def test_csv_with_an_endless_line_isrefused(cwd, capsys):
    (cwd / "line.csv").write_text("x,y,z,c\n" + "1" * (3 << 20) + "\n")
    refused(["field", "stats", "--field", "line.csv"], cwd, capsys, "line.csv", "longer than")


def test_netcdf_over_the_point_limit_isrefused(cwd, capsys, monkeypatch):
    import mbmarl.fields.io as fio

    monkeypatch.setattr(fio, "MAX_POINTS", 100)
    c = np.random.default_rng(0).uniform(size=(20, 20))
    xr.Dataset({"c": (("x", "y"), c)}, coords={"x": np.arange(20.0), "y": np.arange(20.0)}
               ).to_netcdf(cwd / "big.nc")
    refused(["field", "stats", "--field", "big.nc"], cwd, capsys, "big.nc", "400 points")


def test_field_generate_of_a_huge_grid_is_refused_before_work(cwd, capsys):
    refused(["field", "generate", "--out", "f.npz", "--extent", "1e9", "1e9", "1e9"], cwd,
             capsys, "points, more than a field may have")


# ---- (b) coordinates of a sane extent ---------------------------------------------------------


@pytest.mark.parametrize("outlier", [(1e15, 0.0, 0.0), (1e15, 1e15, 1e15)],
                         ids=["one-axis", "all-axes"])
def test_one_outlier_coordinate_isrefused(cwd, capsys, outlier):
    pts, conc = _grid()
    pts[0] = outlier
    _write_csv(cwd / "outlier.csv", pts, conc)
    refused(["field", "stats", "--field", "outlier.csv"], cwd, capsys, "outlier.csv",
             "1e+15", "outlier")


def test_lookup_grid_size_never_wraps_round():
    """The cell count of a huge box, computed in int64, wrapped to a negative number and passed
    the cell limit: the grid then asked for petabytes. Built past the field check here."""
    pts, conc = _grid()
    pts[0] = 1e15
    fld = Field(points=pts, conc=conc)  # not from_arrays: no extent check
    lookup = build_lookup(fld, max_cells=1000)
    assert 0 < int(np.prod(lookup.shape.astype(object))) <= 1000
    assert len(lookup.table) == int(np.prod(lookup.shape.astype(object)))


# ---- (c) non-numeric NetCDF ------------------------------------------------------------------


def test_netcdf_with_a_text_concentration_is_one_line(cwd, capsys):
    c = np.array([["a", "b", "c"], ["d", "e", "f"]], dtype=object)
    xr.Dataset({"c": (("x", "y"), c)}, coords={"x": [0.0, 1.0], "y": [0.0, 1.0, 2.0]}
               ).to_netcdf(cwd / "text.nc")
    refused(["field", "stats", "--field", "text.nc"], cwd, capsys, "text.nc", "not numeric")


def test_netcdf_with_a_text_coordinate_is_one_line(cwd, capsys):
    c = np.random.default_rng(0).uniform(size=(2, 3))
    xr.Dataset({"c": (("x", "y"), c)}, coords={"x": ["a", "b"], "y": [0.0, 1.0, 2.0]}
               ).to_netcdf(cwd / "textx.nc")
    refused(["field", "stats", "--field", "textx.nc"], cwd, capsys, "textx.nc", "not numeric")


# ---- (d) outputs through unique temporary names -----------------------------------------------


def test_field_generate_keeps_a_users_part_file(cwd, capsys):
    (cwd / "f.npz.part").write_text("precious")
    assert cli.main(["field", "generate", "--out", "f.npz", *SMALL_PLUME]) == 0
    assert (cwd / "f.npz.part").read_text() == "precious"
    assert np.load(cwd / "f.npz")["c"].size > 0
    assert sorted(p.name for p in cwd.iterdir()) == ["f.npz", "f.npz.part"]  # no leftovers


def test_field_generate_overwrite_semantics_kept(cwd, capsys):
    (cwd / "f.npz").write_text("old")
    refused(["field", "generate", "--out", "f.npz", *SMALL_PLUME], cwd, capsys, "exists")
    assert cli.main(["field", "generate", "--out", "f.npz", "--overwrite", *SMALL_PLUME]) == 0
    assert np.load(cwd / "f.npz")["c"].size > 0
    assert sorted(p.name for p in cwd.iterdir()) == ["f.npz"]


def test_field_generate_writes_the_format_its_suffix_names(cwd, capsys):
    """No suffix is refused before work (it used to write an NPZ that no reader takes); .csv
    is written as CSV, never an NPZ under a .csv name (issue 24)."""
    assert cli.main(["field", "generate", "--out", "plain", *SMALL_PLUME]) == 2
    assert "written as .npz or .csv" in capsys.readouterr().err
    assert list(cwd.iterdir()) == []
    assert cli.main(["field", "generate", "--out", "leak.csv", *SMALL_PLUME]) == 0
    assert (cwd / "leak.csv").read_text().startswith("x,y,z,c\n")
    from mbmarl.fields import load_field

    assert load_field(cwd / "leak.csv").n > 0


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]], ids=["plain", "overwrite"])
def test_field_generate_into_a_folder_is_refused_before_work(cwd, capsys, monkeypatch,
                                                             overwrite):
    import mbmarl.fields.synth as synth

    def no_work(*args, **kw):
        raise AssertionError("the plume was simulated before the output was checked")

    monkeypatch.setattr(synth, "generate_plume", no_work)
    (cwd / "out.npz").mkdir()
    (cwd / "out.npz" / "mine.txt").write_text("keep")
    refused(["field", "generate", "--out", "out.npz", *overwrite], cwd, capsys, "out.npz",
             "is a folder")


def test_field_plot_into_a_folder_is_refused_before_work(cwd, capsys):
    _write_csv(cwd / "f.csv", *_grid(4))
    (cwd / "fig.png").mkdir()
    refused(["field", "plot", "--field", "f.csv", "--out", "fig.png"], cwd, capsys,
             "fig.png", "is a folder")


def test_field_plot_keeps_a_users_part_file_and_replaces_its_figure(cwd, capsys):
    _write_csv(cwd / "f.csv", *_grid(4))
    (cwd / ".part-fig.png").write_text("precious")
    (cwd / "fig.png").write_text("an old figure")
    assert cli.main(["field", "plot", "--field", "f.csv", "--out", "fig.png"]) == 0
    assert (cwd / ".part-fig.png").read_text() == "precious"
    assert (cwd / "fig.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in cwd.iterdir()) == [".part-fig.png", "f.csv", "fig.png"]
