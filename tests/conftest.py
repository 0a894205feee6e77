"""Shared fixtures: small fields (cheap to compile against), the default field, file writers."""

from __future__ import annotations

import os

# One persistent XLA compilation cache for the whole test run, shared by both xdist workers and
# by the CLI subprocesses the tests start (they inherit the environment): many tests compile
# the same tiny programs, and a clean clone starts with an empty cache. Set before JAX loads.
_CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache",
                      "jax")  # fmt: skip
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
# The suite is compile-bound (tiny programs, run for a few steps): XLA's backend optimizations
# cost more compile time than they save in run time here (test_maac.py: 80 s -> 47 s). Every
# process of the run (CLI subprocesses, Ray workers) inherits it, so runs compared within a
# test are compiled alike. Library code and the studies never set it.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# XLA's newer CPU fusion emitters compile about 3x slower than the older ones for these programs
# (the tiny run of tests/test_run.py: 121 -> 44 s of backend compiling, same cores, one run).
# They may round a float sum differently between two shapes of one program, so `make test-slow`
# (long trainings compared bit for bit across vmap widths) keeps XLA's own by naming the flag.
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    _FLAGS = os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false"
    os.environ["XLA_FLAGS"] = _FLAGS.strip()
# SB3 makes an empty /tmp/SB3-<time> folder for every model trained without a log folder
os.environ.setdefault("SB3_LOGDIR", os.path.join(os.path.dirname(_CACHE), "sb3"))

import csv  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mbmarl.fields import Field, default_field, steady_plume  # noqa: E402

SMOKE_FIG10 = ["--scale", "smoke", "--only", "fig10"]  # the reproduction tests' small request


@pytest.fixture(scope="session")
def small_family(tmp_path_factory):
    """A field family folder of small, short plumes (2 train, 1 held-out; a second to draw)."""
    from mbmarl.fields.family import FamilySpec, save_family
    from mbmarl.fields.synth import PlumeConfig

    base = PlumeConfig(extent=(40.0, 40.0, 6.0), source=(8.0, 20.0, 2.0), spacing=2.0,
                       duration=240.0, average_window=40.0, average_snapshots=4)
    out = tmp_path_factory.mktemp("family") / "fam"
    save_family(FamilySpec(train=2, heldout=1, seed=4, base=base), out)
    return out


@pytest.fixture(scope="session")
def small_field() -> Field:
    """A 3D regular 2 m grid (11 x 11 x 5 = 605 points) with one smooth maximum inside the box.

    (``steady_plume``'s default source (12, 30, 6) lies outside a 20 x 20 box, so pass one.)"""
    return steady_plume(extent=(20.0, 20.0, 8.0), spacing=2.0, source=(10.0, 10.0, 4.0))


@pytest.fixture(scope="session")
def steady_field() -> Field:
    """The default steady field (smooth, single maximum): the control case for searchers."""
    return steady_plume()


@pytest.fixture(scope="session")
def default_fld() -> Field:
    """The built-in default field (lru_cached inside the package, so generated once)."""
    return default_field()


def _grid_field(shape, spacing=1.0, offset=(0.0, 0.0, 0.0), conc=None, name="grid") -> Field:
    """Regular grid of ``shape`` (nx, ny, nz) points; ``conc(i, j, k)`` on integer indices."""
    axes = [np.arange(n) for n in shape]
    ii, jj, kk = (a.reshape(-1) for a in np.meshgrid(*axes, indexing="ij"))
    points = np.stack([ii, jj, kk], axis=1) * float(spacing) + np.asarray(offset, float)
    values = conc(ii, jj, kk) if conc is not None else 1.0 + ii + 0.5 * jj + 0.25 * kk
    return Field.from_arrays(points, np.asarray(values, float), name=name)


@pytest.fixture(scope="session")
def make_grid_field():
    """Factory: ``make_grid_field((nx, ny, nz), spacing, offset, conc=lambda i, j, k: ...)``."""
    return _grid_field


@pytest.fixture
def write_csv(tmp_path):
    """Factory: ``write_csv(name, header, rows) -> Path`` of a CSV under ``tmp_path``."""

    def write(name: str, header, rows) -> Path:
        path = tmp_path / name
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for row in rows:
                w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v
                            for v in row])
        return path

    return write


@pytest.fixture
def utm_cloud_csv(write_csv):
    """An irregular random 3D point cloud with UTM-like offsets, written as a user CSV.

    Returns ``(path, points [N, 3], conc [N])`` with the exact values written."""
    rng = np.random.default_rng(7)
    n = 400
    rel = rng.uniform([0.0, 0.0, 0.0], [60.0, 40.0, 10.0], size=(n, 3))
    points = rel + np.array([500000.0, 4400000.0, -25.0])
    blob = rel[0]
    conc = np.exp(-((rel - blob) ** 2).sum(axis=1) / (2 * 12.0**2))
    path = write_csv("utm_cloud.csv", ["x", "y", "z", "c"], np.column_stack([points, conc]))
    return path, points, conc


@pytest.fixture(scope="session")
def smoke_fig10(tmp_path_factory) -> Path:
    """``mbmarl reproduce --scale smoke --only fig10`` run uninterrupted on the local backend."""
    from mbmarl import cli

    out = tmp_path_factory.mktemp("rep") / "a"
    assert cli.main(["reproduce", *SMOKE_FIG10, "--out", str(out), "--json"]) == 0
    return out
