"""Loading and saving fields: CSV (x, y, z, c), NPZ, gridded NetCDF (through xarray).

Every failure raises :class:`FieldError` whose message names the file and the problem. Sizes
are checked before anything is read whole: an NPZ by what its zip directory and npy headers
declare (a small file can inflate to gigabytes), a CSV by its size, line length and row count,
a NetCDF by its variable's shape; a field holds at most ``MAX_POINTS`` points.
"""

from __future__ import annotations

import csv
import json
import os
from array import array
from pathlib import Path

import numpy as np

from mbmarl.fields.field import MAX_POINTS, Field
from mbmarl.support.errors import FieldError

CONC_NAMES = ("c", "conc", "concentration")
MAX_LINE = 1 << 20  # characters of one CSV line
MAX_CSV_BYTES = MAX_POINTS * 256  # a CSV of MAX_POINTS rows of long numbers
# x, y, z and c as float64 and the generator's metadata: all a field's NPZ needs to hold
MAX_NPZ_BYTES = MAX_POINTS * 4 * 8 + (16 << 20)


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
        where = None
        if suffix == ".csv":
            points, conc, lines = _read_csv(path)
            where = lambda i: f"line {lines[i]}"  # noqa: E731
        elif suffix == ".npz":
            points, conc, saved = _read_npz(path)
        elif suffix in (".nc", ".nc4", ".netcdf", ".cdf"):
            points, conc = _read_netcdf(path)
        else:
            raise FieldError(f"unknown field format '{suffix}' (use .csv, .npz or .nc)")
        meta = {**saved, "file": str(path)}
        return Field.from_arrays(points, conc, name=path.stem, meta=meta, where=where)
    except FieldError as exc:
        raise FieldError(f"{path}: {exc}") from None
    except csv.Error as exc:
        raise FieldError(f"{path}: malformed CSV ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FieldError(f"{path}: unreadable ({exc.__class__.__name__}: {exc})") from None
    except MemoryError:
        raise FieldError(f"{path}: too large to load into this machine's memory") from None


def check_field_suffix(path) -> str:
    """The suffix of a field to write (``.npz`` or ``.csv``), or one :class:`FieldError` line."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise FieldError(f"{path}: a field is written as .npz or .csv (got "
                         f"'{suffix or 'no suffix'}'; NetCDF is read, not written)")
    return suffix


def save_field(fld: Field, path: str | os.PathLike, overwrite: bool = True) -> Path:
    """The format the suffix names: ``.npz`` (points, c and the generator's metadata) or
    ``.csv`` (``x,y[,z],c``, what :func:`load_field` reads back); any other suffix is refused
    (a ``.csv`` holding an NPZ would not load). Written atomically through a new, unique
    temporary file (never a name a user's file could have); an existing ``path`` is replaced
    only with ``overwrite``."""
    from mbmarl.artifacts.folders import atomic_file

    path = Path(path)
    suffix = check_field_suffix(path)
    with atomic_file(path, overwrite=overwrite) as tmp, open(tmp, "wb") as fh:
        if suffix == ".csv":
            names = ["x", "y", "z"][: fld.points.shape[1]] + ["c"]
            table = np.column_stack([fld.points, fld.conc])
            np.savetxt(fh, table, delimiter=",", header=",".join(names), comments="",
                       fmt="%.9g")
        else:  # through the handle: np.savez would append .npz to a name without it
            np.savez_compressed(
                fh, points=fld.points, c=fld.conc,
                meta=np.array(json.dumps(fld.meta, default=str)),
            )
    return path


def _lines(fh):
    """The file's lines, refusing one longer than ``MAX_LINE`` before reading it whole."""
    while line := fh.readline(MAX_LINE + 1):
        if len(line) > MAX_LINE and not line.endswith(("\n", "\r")):
            raise FieldError(f"a line longer than {MAX_LINE:,} characters; not a field CSV")
        yield line


def _read_csv(path: Path):
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        raise FieldError(f"{size:,} bytes, more than a field CSV of at most {MAX_POINTS:,} "
                         f"points can need ({MAX_CSV_BYTES:,})")
    with open(path, newline="", encoding="utf-8-sig") as fh:  # -sig: Excel's byte-order mark
        reader = csv.reader(_lines(fh))
        rows = (r for r in reader if any(cell.strip() for cell in r))
        first = next(rows, None)
        if first is None:
            raise FieldError("empty file")
        header = [h.strip().lower() for h in first]
        twice = sorted({h for h in header if h and header.count(h) > 1})
        if twice:
            raise FieldError(f"column {twice[0]!r} appears twice in the header ({first})")
        cname = next((n for n in CONC_NAMES if n in header), None)
        missing = [n for n in ("x", "y") if n not in header] + ([] if cname else ["c"])
        if missing:
            raise FieldError(f"missing column(s) {', '.join(missing)} (header has {first})")
        cols = [header.index("x"), header.index("y")]
        cols += [header.index("z")] if "z" in header else []
        cols += [header.index(cname)]
        values, lines = array("d"), array("q")
        for row in rows:
            i = reader.line_num
            lines.append(i)
            if len(lines) > MAX_POINTS:
                raise FieldError(f"more than {MAX_POINTS:,} points, the most a field may have")
            if len(row) != len(header):
                raise FieldError(f"line {i} has {len(row)} fields, header has {len(header)}")
            for col in cols:
                cell = row[col]
                try:
                    # ASCII only: float() also reads 1_0 as 10 and Arabic-Indic or
                    # full-width digits, which no CSV writer means as numbers (nan and inf
                    # pass here and are refused with the field's other non-finite values)
                    if not cell.isascii() or "_" in cell:
                        raise ValueError
                    values.append(float(cell))
                except ValueError:
                    raise FieldError(f"non-numeric value {cell!r} on line {i}") from None
    data = np.frombuffer(values, dtype=np.float64).reshape(-1, len(cols)).copy()
    return data[:, :-1], data[:, -1], np.frombuffer(lines, dtype=np.int64)


def _check_npz_size(path: Path) -> None:
    """Refuse an NPZ by what it declares, before decompressing any of it."""
    from mbmarl.support.npz import npz_members

    try:
        members = npz_members(path)
    except ValueError as exc:
        raise FieldError(f"not a valid NPZ file ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise FieldError(f"not a valid NPZ file ({exc.__class__.__name__})") from None
    declared = sum(m.file_size for m in members)
    arrays = sum(m.nbytes for m in members)
    if max(declared, arrays) > MAX_NPZ_BYTES:
        what = "its zip members" if declared >= arrays else "its arrays' headers"
        raise FieldError(f"{max(declared, arrays):,} bytes uncompressed (as {what} declare), "
                         f"more than a field of at most {MAX_POINTS:,} points can need "
                         f"({MAX_NPZ_BYTES:,}); refused before decompressing")
    for m in members:
        if m.shape is not None and m.nbytes // 8 > 3 * MAX_POINTS:
            raise FieldError(f"array {m.name} of shape {list(m.shape)}, more than a field of "
                             f"at most {MAX_POINTS:,} points holds")


def _read_npz(path: Path):
    _check_npz_size(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            wanted = {"points", "x", "y", "z", "meta", *CONC_NAMES}
            arrays = {k: npz[k] for k in npz.files if k in wanted}
    except ValueError as exc:
        raise FieldError(f"not a valid NPZ file ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise FieldError(f"not a valid NPZ file ({exc.__class__.__name__})") from None
    cname = next((n for n in CONC_NAMES if n in arrays), None)
    if cname is None:
        raise FieldError(f"missing array c (has {sorted(arrays)})")
    saved = _read_meta(arrays["meta"]) if "meta" in arrays else {}
    if "points" in arrays:
        points = arrays["points"]
    elif "x" in arrays and "y" in arrays:
        cols = [arrays["x"], arrays["y"]] + ([arrays["z"]] if "z" in arrays else [])
        if not all(_numeric(np.asarray(c).dtype) for c in cols):
            raise FieldError("non-numeric points")
        try:
            points = np.stack([np.asarray(c, dtype=np.float64).reshape(-1) for c in cols], axis=1)
        except ValueError as exc:
            raise FieldError(f"x, y, z arrays do not line up ({exc})") from None
    else:
        raise FieldError(f"missing array points (or x, y) (has {sorted(arrays)})")
    if not _numeric(np.asarray(points).dtype):
        raise FieldError("non-numeric points")
    if not _numeric(np.asarray(arrays[cname]).dtype):
        raise FieldError("non-numeric concentrations")
    return points, arrays[cname], saved


def _read_meta(arr) -> dict:
    """The generator's metadata (JSON text), within the bounds of every artifact's JSON and
    checked as :func:`check_meta` says: a stranger's NPZ writes what it likes there."""
    from mbmarl.settings import bounded

    if arr.ndim != 0 or arr.dtype.kind != "U":
        raise FieldError(f"array meta must be JSON text, got {arr.dtype} of shape "
                         f"{list(arr.shape)}")
    text = str(arr)
    if len(text) > bounded.MAX_JSON_BYTES:
        raise FieldError(f"metadata of {len(text):,} characters, more than the maximum of "
                         f"{bounded.MAX_JSON_BYTES >> 20} MiB")
    try:
        meta = bounded.loads_json(text)
    except bounded.Refused as exc:
        raise FieldError(f"metadata refused: {exc}") from None
    except json.JSONDecodeError as exc:
        raise FieldError(f"malformed metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise FieldError(f"metadata must be a JSON object, got {type(meta).__name__}")
    check_meta(meta)
    return meta


def check_meta(meta: dict) -> None:
    """Every number finite; ``generator`` text; a ``puff-plume`` field's ``config`` a mapping
    whose knobs have :class:`PlumeConfig`'s types; a steady plume's ``current`` and
    ``diffusivity`` numbers. Knobs may be missing: a reader that needs one says so."""
    from dataclasses import fields

    from mbmarl.fields.synth import PlumeConfig

    stack = [(f"{k}", v) for k, v in meta.items()]
    while stack:  # iterative: the parser bounded the depth, not the width
        key, v = stack.pop()
        if isinstance(v, float) and not np.isfinite(v):
            raise FieldError(f"metadata {key} is {v}: a knob must be finite")
        if isinstance(v, dict):
            stack.extend((f"{key}.{k}", x) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((f"{key}[{i}]", x) for i, x in enumerate(v))
    gen = meta.get("generator")
    if gen is not None and not isinstance(gen, str):
        raise FieldError(f"metadata generator must be text, got {type(gen).__name__}")
    knobs = {}
    if gen == "puff-plume" and "config" in meta:
        cfg = meta["config"]
        if not isinstance(cfg, dict):
            raise FieldError("metadata config must be a mapping of the generator's knobs")
        knobs = {f"config.{f.name}": (cfg[f.name], f.default) for f in fields(PlumeConfig)
                 if f.name in cfg}
    elif gen == "steady-advection-diffusion":
        knobs = {k: (meta[k], 0.0) for k in ("current", "diffusivity") if k in meta}
    for key, (v, like) in knobs.items():
        if isinstance(like, tuple):
            ok = isinstance(v, list) and len(v) == len(like) and all(map(_real, v))
        else:
            ok = _real(v)
        if not ok:
            want = f"{len(like)} numbers" if isinstance(like, tuple) else "a number"
            raise FieldError(f"metadata {key} must be {want}, got {str(v)[:60]!r}")


def _real(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _read_netcdf(path: Path):
    import xarray as xr

    try:
        # no default indexes: xarray would read every dimension coordinate at once, before
        # the sizes below are checked
        ds = xr.open_dataset(path, create_default_indexes=False)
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
        if da.size > MAX_POINTS or max(da.shape, default=0) > MAX_POINTS:
            raise FieldError(f"variable {cname} of shape {list(da.shape)}: {da.size:,} points, "
                             f"more than a field may have ({MAX_POINTS:,})")
        if not _numeric(da.dtype):
            raise FieldError(f"variable {cname} is not numeric (dtype {da.dtype})")
        order = [d for d in ("x", "y", "z") if d in dims]
        da = da.transpose(*order)
        try:
            coords = [np.asarray(da[d].values) for d in order]
            bad = [d for d, c in zip(order, coords, strict=True) if not _numeric(c.dtype)]
            if bad:
                raise FieldError(f"coordinate {bad[0]} is not numeric "
                                 f"(dtype {coords[order.index(bad[0])].dtype})")
            coords = [c.astype(np.float64) for c in coords]
            values = np.asarray(da.values).astype(np.float64).reshape(-1)
        except FieldError:
            raise
        except Exception as exc:  # xarray, h5py and numpy raise many types for bad data
            raise FieldError(f"unreadable variable {cname} ({exc.__class__.__name__})") from None
        mesh = np.meshgrid(*coords, indexing="ij")
        points = np.stack([m.reshape(-1) for m in mesh], axis=1)
    return points, values


def _numeric(dtype) -> bool:
    return np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)
