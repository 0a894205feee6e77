"""The packages a plain ``pip install mbmarl`` leaves out, and the extra that brings each.

The main job (``mbmarl run``: collect, train, evaluate, report) needs only the core; reading
netCDF/HDF5 fields, the Gymnasium / PettingZoo / Minari faces, ONNX export and TensorBoard
files each pull large packages (pandas, onnxruntime, ...) that a first run or a cluster worker
does not need. pyproject.toml's extras and this table must agree (tested).
"""

from __future__ import annotations

EXTRAS = {
    "netcdf": ("xarray", "h5netcdf", "h5py"),
    "gym": ("gymnasium", "pettingzoo", "minari"),
    "onnx": ("onnx", "onnxruntime"),
    "tensorboard": ("tensorboardX",),
}
EXTRA_OF = {module: extra for extra, modules in EXTRAS.items() for module in modules}


def missing(exc: BaseException) -> str | None:
    """The one-line message for an import of an optional package that is not installed
    (``None`` for any other error)."""
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    top = exc.name.split(".")[0]
    extra = EXTRA_OF.get(top)
    if extra is None:
        return None
    return (f"this needs the optional package {top}, which is not installed: "
            f"pip install 'mbmarl[{extra}]' (or 'mbmarl[all]')")
