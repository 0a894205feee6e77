"""Issue 39, group D: fields checked for scale and shape, their untrusted metadata, and the
numeric knobs measured against a field (step size, detection range, belief spacing, slices).

Every refused case through ``mbmarl.cli.main``: exit 2, one ``mbmarl: error:`` line naming
the cause, no traceback, the folder untouched (``hostile.refused``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hostile import refused

from mbmarl.algos.registry import INFOTAXIS
from mbmarl.envs.plume import PlumeEnv
from mbmarl.fields import Field, load_field
from mbmarl.settings.config_files import load_config_file
from mbmarl.support.errors import InputError


def _grid(n=20):
    """A flat n x n grid one unit apart, with one smooth bump."""
    axes = np.arange(n, dtype=float)
    xy = np.stack(np.meshgrid(axes, axes, indexing="ij"), -1).reshape(-1, 2)
    pts = np.column_stack([xy, np.zeros(len(xy))])
    return pts, np.exp(-((pts - 5.0) ** 2).sum(1) / 20.0)


def _csv(path: Path, pts, conc) -> Path:
    rows = "".join(",".join(repr(float(v)) for v in (*p, c)) + "\n"
                   for p, c in zip(pts, conc, strict=True))
    path.write_text("x,y,z,c\n" + rows)
    return path


@pytest.fixture
def cwd(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _stats(name):
    return ["field", "stats", "--field", name, "--json"]


# ---- case 7: one outlier; coordinates float32 cannot hold ------------------------------------


def test_one_outlier_point_that_makes_the_lookup_coarse_is_refused_by_line(cwd, capsys):
    """A 20 x 20 grid plus a point at x = 1e11 was accepted: y read as flat, 28 km cells,
    5 of 401 points reachable."""
    pts, conc = _grid()
    _csv(cwd / "out.csv", np.vstack([pts, [1e11, 0.0, 0.0]]), np.append(conc, 0.0))
    refused(_stats("out.csv"), cwd, capsys, "out.csv", "spacings wide (at most 8)",
            "line 402 at (1e+11, 0, 0) an outlier")


def test_a_far_point_the_lookup_still_resolves_is_kept():
    pts, conc = _grid()
    fld = Field.from_arrays(np.vstack([pts, [1e3, 0.0, 0.0]]), np.append(conc, 0.0))
    assert fld.n == 401 and fld.active_axes == (0, 1)


@pytest.mark.parametrize("scale", [1e300, 1e30], ids=["1e300", "1e30"])
def test_coordinates_past_float32_are_refused_before_the_step_size_is_blamed(cwd, capsys, scale):
    pts, conc = _grid()
    _csv(cwd / "big.csv", pts * scale, conc)
    refused(_stats("big.csv"), cwd, capsys, "big.csv", "float32", "rescale the coordinates")
    # bench env took the field and blamed a step size nobody gave (inf in float32)
    refused(["bench", "env", "--field", "big.csv", "--steps", "1", "--repeats", "1"], cwd,
            capsys, "big.csv", "float32")


def test_a_span_past_float64_is_refused_without_warnings(cwd, capsys):
    pts, conc = _grid()
    pts[0, 0], pts[1, 0] = -1e308, 1e308  # each finite, their span is not
    _csv(cwd / "span.csv", pts, conc)
    refused(_stats("span.csv"), cwd, capsys, "span.csv", "[inf, 19, 0]", "line 2")


def test_points_float32_cannot_tell_apart_are_refused_by_line(cwd, capsys):
    pts, conc = _grid()
    _csv(cwd / "f32.csv", np.vstack([pts, [19.0000005, 5.0, 0.0]]), np.append(conc, 0.5))
    refused(_stats("f32.csv"), cwd, capsys, "line 387 (19, 5, 0) and line 402", "float32")


# ---- CSV: strict numbers, rows of the header's width, one reading per place ------------------


@pytest.mark.parametrize("cell", ["\u0661\u0662", "1_0", "\uff11", "\u00a01"],
                         ids=["arabic-indic", "underscore", "full-width", "nbsp"])
def test_csv_numbers_python_reads_but_no_csv_means_are_refused(cwd, capsys, cell):
    (cwd / "d.csv").write_text(f"x,y,z,c\n1,2,3,0.1\n{cell},5,6,0.9\n", encoding="utf-8")
    refused(_stats("d.csv"), cwd, capsys, "non-numeric value", "line 3")


@pytest.mark.parametrize("body, needle", [
    ("x,y,z,c\n1,2,3,0.1\n4,5,6,0.9,7\n", "line 3 has 5 fields, header has 4"),
    ("x,y,x,c\n1,2,3,0.1\n4,5,6,0.9\n", "column 'x' appears twice"),
    ("x,y,z,c\n1,2,3,0.1\n4,5,6,0.9\n7,8,9,0.3\n4,5,6.0,0.8\n",
     "line 3 and line 5 are one place (4, 5, 6) with different readings (0.9 and 0.8)"),
], ids=["extra-column", "twice-named-column", "conflicting-duplicate"])
def test_csv_shape_errors_name_the_line(cwd, capsys, body, needle):
    (cwd / "s.csv").write_text(body)
    refused(_stats("s.csv"), cwd, capsys, "s.csv", needle)


def test_a_point_given_twice_with_one_reading_is_merged(tmp_path):
    path = tmp_path / "twice.csv"
    path.write_text("x,y,z,c\n1,2,3,0.1\n4,5,6,0.9\n4,5,6,0.9\n7,8,9,0.3\n4,5,6,0.9\n")
    fld = load_field(path)
    np.testing.assert_array_equal(fld.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(fld.conc, [0.1, 0.9, 0.3])


# ---- case 8: untrusted metadata ----------------------------------------------------------


def _npz(path: Path, meta) -> Path:
    pts, conc = _grid(6)
    np.savez(path, points=pts, c=conc, meta=np.array(meta))
    return path


@pytest.mark.parametrize("meta, needle", [
    ('{"a": ' + "1" * 5000 + "}", "more than 100 digits"),
    ('{"generator": "puff-plume", "config": {"current": NaN}}', "config.current is nan"),
    ('{"generator": "puff-plume", "config": {"extent": [1, 2]}}', "config.extent must be 3"),
    ('{"generator": "puff-plume", "config": {"current": "fast"}}', "must be a number"),
    ('{"generator": "steady-advection-diffusion", "diffusivity": Infinity}', "is inf"),
    ('{"generator": 7}', "generator must be text"),
    ("[1, 2]", "must be a JSON object"),
    ("{not json", "malformed metadata"),
], ids=["5000-digits", "nan-knob", "short-extent", "text-knob", "inf-knob", "generator",
        "list", "malformed"])
def test_field_metadata_is_bounded_and_typed(cwd, capsys, meta, needle):
    _npz(cwd / "m.npz", meta)
    refused(_stats("m.npz"), cwd, capsys, "m.npz", needle)


def test_metadata_that_is_no_text_is_refused(cwd, capsys):
    pts, conc = _grid(6)
    np.savez(cwd / "m.npz", points=pts, c=conc, meta=np.arange(3))
    refused(_stats("m.npz"), cwd, capsys, "array meta must be JSON text")


def test_the_oracle_on_a_field_without_a_knob_names_it(cwd, capsys):
    cfg = {"current": 0.1, "current_heading": 0.0, "diffusivity": 0.01, "turbulence": 0.1,
           "threshold": 1e-3}  # no shear_bottom: a KeyError before
    _npz(cwd / "k.npz", json.dumps({"generator": "puff-plume", "config": cfg}))
    refused(["baseline", INFOTAXIS, "--field", "k.npz", "--trials", "1", "--max-steps", "2",
             "--set", "model=known"], cwd, capsys, "model = known needs a generated field's "
            "knobs", "config.shear_bottom")


@pytest.mark.parametrize("meta, needle", [
    ({"generator": "steady-advection-diffusion", "diffusivity": 1.0}, "no number current"),
    ({"generator": "steady-advection-diffusion", "current": 0.1, "diffusivity": float("nan")},
     "diffusivity = nan"),
    ({"generator": "puff-plume", "config": {"current": 0.1, "shear_bottom": 0.4,
                                            "current_heading": 0.0, "diffusivity": 0.0,
                                            "turbulence": 0.0, "threshold": 1e-3}},
     "diffusivity = 0.0"),
    ({"generator": "puff-plume"}, "no number config.current"),
], ids=["missing-current", "nan-diffusivity", "zero-diffusivity", "no-config"])
def test_the_oracle_refuses_knobs_no_search_can_use(meta, needle):
    from mbmarl.algos.infotaxis_config import InfotaxisConfig, physics

    pts, conc = _grid(6)
    fld = Field.from_arrays(pts, conc, meta=meta)  # a field built in code is not checked
    with pytest.raises(InputError, match="model = known") as err:
        physics(fld, InfotaxisConfig(model="known"))
    assert needle in str(err.value)


def test_a_knob_the_user_gives_is_not_needed_from_the_field():
    from mbmarl.algos.infotaxis_config import InfotaxisConfig, physics

    pts, conc = _grid(6)
    meta = {"generator": "puff-plume", "config": {"current_heading": 0.0, "diffusivity": 0.01,
                                                  "turbulence": 0.1, "threshold": 1e-3}}
    fld = Field.from_arrays(pts, conc, meta=meta)
    phys = physics(fld, InfotaxisConfig(model="known", current=0.2))
    assert float(phys.current[0]) == 0.2 and float(phys.diffusivity[0]) == pytest.approx(0.11)


# ---- knobs measured against the field ------------------------------------------------------


@pytest.mark.parametrize("kw, needle", [
    ({"step_size": 1e39}, "step_size must lie in [0.001, 26.9]"),
    ({"step_size": 1e-320}, "step_size must lie in [0.001, 26.9]"),
    ({"step_size": float("inf")}, "step_size"),
    ({"detection_range": 1e39}, "detection_range must lie in [0, 26.9]"),
    ({"detection_range": float("nan")}, "detection_range"),
], ids=["huge-step", "subnormal-step", "inf-step", "huge-range", "nan-range"])
def test_step_and_detection_range_are_bounded_by_the_field(kw, needle):
    pts, conc = _grid()
    with pytest.raises(InputError) as err:
        PlumeEnv(Field.from_arrays(pts, conc), 1, **kw)
    assert needle in str(err.value)


def test_a_step_float32_cannot_add_is_refused():
    """On a box 1e6 wide a step of 1e-3 spacing vanishes in float32 (its ulp there: 0.0625)."""
    axes = np.arange(0.0, 1e6 + 1, 1e4)
    pts = np.stack(np.meshgrid(axes, axes, indexing="ij"), -1).reshape(-1, 2)
    fld = Field.from_arrays(pts, np.exp(-(pts**2).sum(1) / 1e11))
    with pytest.raises(InputError, match=r"step_size must lie in \[10, "):
        PlumeEnv(fld, 1, step_size=0.05)
    assert PlumeEnv(fld, 1, step_size=10.0).step_size == 10.0


def test_step_size_from_the_command_line_is_one_line(cwd, capsys):
    pts, conc = _grid()
    _csv(cwd / "ok.csv", pts, conc)
    refused(["baseline", INFOTAXIS, "--field", "ok.csv", "--trials", "1",
             "--step-size", "1e39"], cwd, capsys, "step_size must lie in")


def test_a_belief_spacing_far_below_the_field_is_refused_before_building(cwd, capsys):
    pts, conc = _grid()
    _csv(cwd / "ok.csv", pts, conc)
    refused(["baseline", INFOTAXIS, "--field", "ok.csv", "--trials", "1",
             "--set", "belief_spacing=1e-9"], cwd, capsys, "too large", "belief")


@pytest.mark.parametrize("slices", ["0", "-1", "1000"])
def test_field_plot_slices_out_of_range_is_refused_before_work(cwd, capsys, slices):
    refused(["field", "plot", "--out", "f.png", "--slices", slices], cwd, capsys, "--slices")


@pytest.mark.parametrize("suffix, text", [(".toml", "seeds = 2\n"), (".json", '{"seeds": 2}')])
def test_a_config_with_a_byte_order_mark_reads(tmp_path, suffix, text):
    path = tmp_path / f"c{suffix}"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert load_config_file(path) == {"seeds": 2}
