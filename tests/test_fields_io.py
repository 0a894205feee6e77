"""Field loaders and savers, and how bad field files reach the user through the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.fields import Field, load_field, save_field
from mbmarl.support.errors import FieldError

xr = pytest.importorskip("xarray")


def _sorted(points, conc):
    order = np.lexsort(points.T[::-1])
    return points[order], conc[order]


def _assert_same_field(fld: Field, points, conc, atol=0.0):
    points = np.asarray(points, float)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    p1, c1 = _sorted(fld.points, fld.conc)
    p2, c2 = _sorted(points, np.asarray(conc, float))
    np.testing.assert_allclose(p1, p2, rtol=0, atol=atol)
    np.testing.assert_allclose(c1, c2, rtol=1e-12, atol=0)


@pytest.fixture
def cloud():
    rng = np.random.default_rng(11)
    points = rng.uniform(-50, 50, size=(30, 3)) + [600000.0, 5000000.0, 0.0]
    conc = rng.uniform(0, 2, size=30)
    return points, conc


# ---- loaders ---------------------------------------------------------------------------------


@pytest.mark.parametrize("header", [["x", "y", "z", "c"], ["c", "z", "y", "x"],
                                    ["Z", " conc ", "X", "Y"], ["concentration", "x", "z", "y"]])
def test_csv_columns_in_any_order(write_csv, cloud, header):
    points, conc = cloud
    cols = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2], "c": conc}
    name = {"conc": "c", "concentration": "c"}
    data = np.column_stack([cols[name.get(h.strip().lower(), h.strip().lower())]
                            for h in header])
    fld = load_field(write_csv("f.csv", header, data))
    np.testing.assert_array_equal(fld.points, points)  # row order kept, exact values
    np.testing.assert_array_equal(fld.conc, conc)


def test_csv_without_z_is_flat(write_csv, cloud):
    points, conc = cloud
    fld = load_field(write_csv("flat.csv", ["y", "c", "x"],
                               np.column_stack([points[:, 1], conc, points[:, 0]])))
    _assert_same_field(fld, points[:, :2], conc)
    assert fld.active_axes == (0, 1)


def test_npz_points_and_c(tmp_path, cloud):
    points, conc = cloud
    np.savez(tmp_path / "a.npz", points=points, c=conc)
    _assert_same_field(load_field(tmp_path / "a.npz"), points, conc)


def test_npz_x_y_z_c(tmp_path, cloud):
    points, conc = cloud
    np.savez(tmp_path / "b.npz", x=points[:, 0], y=points[:, 1], z=points[:, 2], c=conc)
    _assert_same_field(load_field(tmp_path / "b.npz"), points, conc)


def _gridded(dims):
    rng = np.random.default_rng(5)
    coords = {"x": np.array([10.0, 12.0, 14.0, 16.0]), "y": np.array([-3.0, 0.0, 3.0]),
              "z": np.array([-8.0, -4.0])}
    shape = tuple(len(coords[d]) for d in dims)
    values = rng.uniform(0, 1, size=shape)
    ds = xr.Dataset({"c": (dims, values)}, coords={d: coords[d] for d in dims})
    # the expected points: every grid node with its value
    mesh = np.meshgrid(*[coords[d] for d in dims], indexing="ij")
    flat = {d: m.reshape(-1) for d, m in zip(dims, mesh, strict=True)}
    pts = np.column_stack([flat[d] for d in ("x", "y", "z") if d in dims])
    return ds, pts, values.reshape(-1)


@pytest.mark.parametrize("dims", [("x", "y", "z"), ("z", "y", "x"), ("x", "y"), ("y", "x")])
def test_netcdf_gridded(tmp_path, dims):
    ds, pts, values = _gridded(dims)
    path = tmp_path / "g.nc"
    ds.to_netcdf(path)
    fld = load_field(path)
    assert fld.n == values.size
    _assert_same_field(fld, pts, values)
    assert len(fld.active_axes) == len(dims)


def test_save_load_round_trip(tmp_path, small_field):
    path = save_field(small_field, tmp_path / "sub" / "f.npz")
    assert path.exists() and not list(path.parent.glob("*.part"))
    back = load_field(path)
    np.testing.assert_array_equal(back.points, small_field.points)
    np.testing.assert_array_equal(back.conc, small_field.conc)
    assert back.digest == small_field.digest


def test_save_load_round_trip_offset_cloud(tmp_path, cloud):
    fld = Field.from_arrays(*cloud)
    back = load_field(save_field(fld, tmp_path / "cloud.npz"))
    assert back.digest == fld.digest
    assert back.spacing == fld.spacing


def test_loader_errors_are_field_errors_naming_the_file(tmp_path):
    path = tmp_path / "nope.csv"
    with pytest.raises(FieldError, match="nope.csv"):
        load_field(path)


# ---- bad input through the CLI ---------------------------------------------------------------

HEADER = "x,y,z,c\n"


def _text(name, body):
    def make(tmp_path):
        path = tmp_path / name
        path.write_text(body, encoding="utf-8")
        return path

    return make


def _bytes(name, body):
    def make(tmp_path):
        path = tmp_path / name
        path.write_bytes(body)
        return path

    return make


def _directory(tmp_path):
    path = tmp_path / "adir.npz"
    path.mkdir()
    return path


def _npz(name, **arrays):
    def make(tmp_path):
        path = tmp_path / name
        np.savez(path, **arrays)
        return path

    return make


def _netcdf_bad_dims(tmp_path):
    path = tmp_path / "dims.nc"
    xr.Dataset({"c": (("t", "x"), np.random.default_rng(0).uniform(size=(3, 4)))}).to_netcdf(path)
    return path


GARBAGE = bytes(np.random.default_rng(0).integers(0, 256, 600, dtype=np.uint8))

BAD_INPUTS = {
    "missing-column": _text("missing.csv", "x,y,z\n1,2,3\n4,5,6\n"),
    "nan": _text("nan.csv", HEADER + "1,2,3,nan\n4,5,6,1\n"),
    "nan-coordinate": _text("nanxy.csv", HEADER + "1,nan,3,0.5\n4,5,6,1\n"),
    "inf": _text("inf.csv", HEADER + "1,2,3,inf\n4,5,6,1\n"),
    "negative": _text("neg.csv", HEADER + "1,2,3,-0.5\n4,5,6,1\n"),
    "one-point": _text("one.csv", HEADER + "1,2,3,1\n"),
    "header-only": _text("header.csv", HEADER),
    "all-equal": _text("equal.csv", HEADER + "1,2,3,0.5\n4,5,6,0.5\n7,8,9,0.5\n"),
    "non-numeric": _text("text.csv", HEADER + "1,2,3,high\n4,5,6,1\n"),
    "short-row": _text("short.csv", HEADER + "1,2,3\n4,5,6,1\n"),
    "empty": _text("empty.csv", ""),
    "blank-lines": _text("blank.csv", "\n\n  \n"),
    "garbage-csv": _bytes("garbage.csv", GARBAGE),
    "directory": _directory,
    "garbage-npz": _bytes("garbage.npz", GARBAGE),
    "npz-without-c": _npz("noc.npz", points=np.ones((3, 3))),
    "npz-text-c": _npz("textc.npz", points=np.arange(6.0).reshape(2, 3), c=np.array(["a", "b"])),
    "garbage-nc": _bytes("garbage.nc", GARBAGE),
    "netcdf-bad-dims": _netcdf_bad_dims,
    "unknown-suffix": _text("field.txt", HEADER + "1,2,3,1\n4,5,6,2\n"),
    "nonexistent": lambda tmp_path: tmp_path / "does" / "not" / "exist.csv",
}


def _assert_one_line_error(rc, out, err, path):
    assert rc == 2
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]


@pytest.mark.parametrize("make", list(BAD_INPUTS.values()), ids=list(BAD_INPUTS))
def test_bad_field_via_cli_is_one_line_exit_2(tmp_path, capsys, make):
    path = make(tmp_path)
    rc = cli.main(["field", "stats", "--field", str(path), "--json"])
    out, err = capsys.readouterr()
    _assert_one_line_error(rc, out, err, path)


def test_coincident_points_error_names_the_file(tmp_path, capsys):
    path = _text("same.csv", HEADER + "1,2,3,0.1\n1,2,3,0.9\n")(tmp_path)
    rc = cli.main(["field", "stats", "--field", str(path), "--json"])
    out, err = capsys.readouterr()
    _assert_one_line_error(rc, out, err, path)


def test_csv_with_byte_order_mark(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + (HEADER + "1,2,3,0.1\n4,5,6,0.9\n").encode())
    assert load_field(path).n == 2


def test_csv_cell_over_the_csv_field_limit(tmp_path, capsys):
    path = _text("quote.csv", HEADER + '1,2,3,"0.5\n' + "4,5,6,1\n" * 20000)(tmp_path)
    try:
        rc = cli.main(["field", "stats", "--field", str(path), "--json"])
    except Exception as exc:  # noqa: BLE001 - the bug: the error escapes main()
        rc = repr(exc)
    out, err = capsys.readouterr()
    _assert_one_line_error(rc, out, err, path)


def test_bad_field_via_subprocess(tmp_path):
    path = BAD_INPUTS["nan"](tmp_path)
    proc = subprocess.run([sys.executable, "-m", "mbmarl.cli", "field", "stats", "--field",
                           str(path), "--json"], capture_output=True, text=True, timeout=120)
    _assert_one_line_error(proc.returncode, proc.stdout, proc.stderr, path)


@pytest.mark.parametrize("bad", ["negative", "garbage-npz", "nonexistent"])
def test_field_plot_with_bad_field_writes_nothing(tmp_path, capsys, bad):
    path = BAD_INPUTS[bad](tmp_path)
    out_dir = tmp_path / "figs"
    out = out_dir / "field.png"
    rc = cli.main(["field", "plot", "--field", str(path), "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    assert not out_dir.exists() or not any(out_dir.iterdir())
