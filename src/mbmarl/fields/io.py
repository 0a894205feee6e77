"""Loading and saving fields: CSV (x, y, z, c), NPZ, gridded NetCDF (through xarray).

Every failure raises :class:`FieldError` whose message names the file and the problem.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np

from mbmarl.errors import FieldError
from mbmarl.fields.field import Field

CONC_NAMES = ("c", "conc", "concentration")


def load_field(path: str | os.PathLike) -> Field:
    path = Path(path)
    try:
        if not path.exists():
            raise FieldError("no such file")
        if path.is_dir():
            raise FieldError("is a directory, not a field file")
        if path.stat().st_size == 0:
            raise FieldError("empty file")
        suffix = path.suffix.lower()
        saved: dict = {}
        if suffix == ".csv":
            points, conc = _read_csv(path)
        elif suffix == ".npz":
            points, conc, saved = _read_npz(path)
        elif suffix in (".nc", ".nc4", ".netcdf", ".cdf"):
            points, conc = _read_netcdf(path)
        else:
            raise FieldError(f"unknown field format '{suffix}' (use .csv, .npz or .nc)")
        meta = {**saved, "file": str(path)}
        return Field.from_arrays(points, conc, name=path.stem, meta=meta)
    except FieldError as exc:
        raise FieldError(f"{path}: {exc}") from None
    except csv.Error as exc:
        raise FieldError(f"{path}: malformed CSV ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FieldError(f"{path}: unreadable ({exc.__class__.__name__}: {exc})") from None


def save_field(fld: Field, path: str | os.PathLike) -> Path:
    """NPZ with points, c and the generator's metadata; written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        np.savez_compressed(
            fh, points=fld.points, c=fld.conc, meta=np.array(json.dumps(fld.meta, default=str))
        )
    os.replace(tmp, path)
    return path


def _read_csv(path: Path):
    with open(path, newline="", encoding="utf-8-sig") as fh:  # -sig: Excel's byte-order mark
        rows = list(csv.reader(fh))
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise FieldError("empty file")
    header = [h.strip().lower() for h in rows[0]]
    cname = next((n for n in CONC_NAMES if n in header), None)
    missing = [n for n in ("x", "y") if n not in header] + ([] if cname else ["c"])
    if missing:
        raise FieldError(f"missing column(s) {', '.join(missing)} (header has {rows[0]})")
    cols = [header.index("x"), header.index("y")]
    cols += [header.index("z")] if "z" in header else []
    cols += [header.index(cname)]
    data = np.empty((len(rows) - 1, len(cols)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise FieldError(f"line {i} has {len(row)} fields, header has {len(header)}")
        for j, col in enumerate(cols):
            try:
                data[i - 2, j] = float(row[col])
            except ValueError:
                raise FieldError(f"non-numeric value {row[col]!r} on line {i}") from None
    return data[:, :-1], data[:, -1]


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except ValueError as exc:
        raise FieldError(f"not a valid NPZ file ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise FieldError(f"not a valid NPZ file ({exc.__class__.__name__})") from None
    cname = next((n for n in CONC_NAMES if n in arrays), None)
    if cname is None:
        raise FieldError(f"missing array c (has {sorted(arrays)})")
    try:
        saved = json.loads(str(arrays["meta"])) if "meta" in arrays else {}
    except json.JSONDecodeError:
        saved = {}
    if "points" in arrays:
        points = arrays["points"]
    elif "x" in arrays and "y" in arrays:
        cols = [arrays["x"], arrays["y"]] + ([arrays["z"]] if "z" in arrays else [])
        try:
            points = np.stack([np.asarray(c, dtype=np.float64).reshape(-1) for c in cols], axis=1)
        except ValueError as exc:
            raise FieldError(f"x, y, z arrays do not line up ({exc})") from None
    else:
        raise FieldError(f"missing array points (or x, y) (has {sorted(arrays)})")
    if not np.issubdtype(np.asarray(points).dtype, np.number):
        raise FieldError("non-numeric points")
    if not np.issubdtype(np.asarray(arrays[cname]).dtype, np.number):
        raise FieldError("non-numeric concentrations")
    return points, arrays[cname], saved if isinstance(saved, dict) else {}


def _read_netcdf(path: Path):
    import xarray as xr

    try:
        ds = xr.open_dataset(path)
    except Exception as exc:  # xarray raises many types for a bad file
        raise FieldError(f"not a readable NetCDF file ({exc.__class__.__name__})") from None
    with ds:
        names = list(ds.data_vars)
        cname = next((n for n in CONC_NAMES if n in names), names[0] if len(names) == 1 else None)
        if cname is None:
            raise FieldError(f"missing variable c (has {names})")
        da = ds[cname]
        dims = list(da.dims)
        missing = [d for d in ("x", "y") if d not in dims]
        if missing or not set(dims) <= {"x", "y", "z"}:
            raise FieldError(f"variable {cname} must be gridded over dims x, y[, z]; has {dims}")
        order = [d for d in ("x", "y", "z") if d in dims]
        da = da.transpose(*order)
        coords = [np.asarray(da[d].values, dtype=np.float64) for d in order]
        mesh = np.meshgrid(*coords, indexing="ij")
        points = np.stack([m.reshape(-1) for m in mesh], axis=1)
        values = np.asarray(da.values, dtype=np.float64).reshape(-1)
    return points, values
