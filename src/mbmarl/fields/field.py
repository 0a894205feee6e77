"""A field: 3D points with one concentration each, and the O(1) nearest-point lookup table."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from mbmarl.support.errors import FieldError

FLAT_TOL = 1e-9  # an axis whose extent is below this (relative) is flat: the field is 2D
MAX_POINTS = 10_000_000  # points of one field (the default field has 28,611)
# The compiled search holds positions relative to the lower corner in float32 and compares
# squared distances, which are normal float32 numbers between 1.2e-38 and 3.4e38: a spacing
# and an extent inside [1e-18, 1e18] keep them so, with room for a step beyond the box.
MIN_SCALE, MAX_SCALE = 1e-18, 1e18
LOOKUP_CELLS = 4_000_000  # cells of the nearest-point lookup (see build_lookup)
# The lookup's cell edge, in spacings, beyond which a field is refused. A snap is exact up to
# a cell and a move of one spacing must reach a neighbour, so cells must stay near the
# spacing. Only a field of more points than cells needs them wider: a grid or a uniform cloud
# of the most points allowed needs at most 3.7 (7.3 for a cloud along a line); one outlier
# far out needs thousands (a point at 1e11 among points a metre apart: 25,000).
MAX_CELL_SPACINGS = 8.0


@dataclass(frozen=True, eq=False)
class Field:
    """Points ``[N, 3]`` (any units, any offset) with concentrations ``[N]`` (>= 0)."""

    points: np.ndarray
    conc: np.ndarray
    name: str = "field"
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_arrays(cls, points, conc, name="field", meta=None, where=None) -> Field:
        """Validate and build; every problem raises :class:`FieldError` naming it.

        ``where(i)`` says where the ``i``-th point came from (a CSV's line; default
        ``point i``). Points given twice with the same reading are merged (the first kept);
        with different readings, or distinct but equal in the compiled search's float32
        positions, they are refused naming both."""
        try:
            points = np.asarray(points, dtype=np.float64)
            conc = np.asarray(conc, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise FieldError(f"non-numeric values ({exc})") from None
        if points.ndim != 2 or points.shape[1] not in (2, 3):
            raise FieldError(f"points must have shape [N, 3], got {list(points.shape)}")
        if points.shape[1] == 2:
            points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
        if len(points) != len(conc):
            raise FieldError(f"{len(points)} points but {len(conc)} concentrations")
        if len(points) < 2:
            raise FieldError(f"a field needs at least two points, got {len(points)}")
        if len(points) > MAX_POINTS:
            raise FieldError(f"{len(points):,} points, more than a field may have "
                             f"({MAX_POINTS:,})")
        for label, arr in (("coordinates", points), ("concentrations", conc)):
            bad = ~np.isfinite(arr)
            if bad.any():
                kind = "NaN" if np.isnan(arr).any() else "inf"
                raise FieldError(f"{kind} in {label} ({int(bad.sum())} values)")
        if (conc < 0).any():
            raise FieldError(f"negative concentration (min {conc.min():.6g})")
        where = where or (lambda i: f"point {i}")
        _check_scale(points, where)
        keep = _distinct(points, conc, where)
        if keep is not None:
            points, conc = points[keep], conc[keep]
            first = where
            where = lambda i: first(int(keep[i]))  # noqa: E731 (the caller's numbering)
        if len(points) < 2:
            raise FieldError("all points coincide")
        if np.all(conc == conc[0]):
            raise FieldError(f"all concentrations are equal ({conc[0]:.6g}): nothing to search")
        fld = cls(points=points, conc=conc, name=name, meta=dict(meta or {}))
        fld.check_extent(where)
        return fld

    def check_extent(self, where=lambda i: f"point {i}") -> None:
        """Refuse a box too large for the spacing of its points (an outlier: one point at 1e11
        among points a metre apart). The lookup grid covers the whole box in at most
        ``LOOKUP_CELLS`` cells; when they must be wider than ``MAX_CELL_SPACINGS`` spacings,
        most points could never be reached and a move would snap back where it started."""
        spacing = self.spacing
        if spacing < MIN_SCALE:
            raise FieldError(f"neighbouring points lie {spacing:.3g} apart, closer than the "
                             f"compiled search resolves (at least {MIN_SCALE:g}); rescale the "
                             "coordinates")
        _, edge = lookup_dims(self.extent, self.active_axes, spacing / 2.0, LOOKUP_CELLS)
        if edge > MAX_CELL_SPACINGS * spacing:
            span = ", ".join(f"{e:.3g}" for e in self.extent)
            raise FieldError(
                f"coordinates span [{span}] but neighbouring points lie {spacing:.3g} apart: "
                f"the nearest-point lookup ({LOOKUP_CELLS:,} cells) would need cells "
                f"{edge / spacing:.3g} spacings wide (at most {MAX_CELL_SPACINGS:g}), so most "
                "points could never be reached; "
                f"{_suspect(self.points, where, 'its points are spread too unevenly')}")

    @property
    def n(self) -> int:
        return len(self.conc)

    @property
    def lower(self) -> np.ndarray:
        return self.points.min(axis=0)

    @property
    def upper(self) -> np.ndarray:
        return self.points.max(axis=0)

    @property
    def extent(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def active_axes(self) -> tuple[int, ...]:
        """Axes along which the field extends; a flat field (all z equal) has (0, 1)."""
        scale = max(float(self.extent.max()), 1.0)
        return tuple(i for i in range(3) if self.extent[i] > FLAT_TOL * scale)

    @property
    def source_index(self) -> int:
        return int(np.argmax(self.conc))

    @property
    def source(self) -> np.ndarray:
        return self.points[self.source_index]

    @property
    def max_concentration(self) -> float:
        return float(self.conc.max())

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.points)

    @cached_property
    def spacing(self) -> float:
        """Median distance from a point to its nearest other point: the field's resolution."""
        d, _ = self.tree.query(self.points, k=2)
        nn = d[:, 1]
        nn = nn[nn > 0]
        if len(nn) == 0:
            raise FieldError("all points coincide")
        return float(np.median(nn))

    @cached_property
    def digest(self) -> str:
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.points).tobytes())
        h.update(np.ascontiguousarray(self.conc).tobytes())
        return h.hexdigest()[:16]

    def bounds(self) -> list[list[float]]:
        return [self.lower.tolist(), self.upper.tolist()]


@dataclass(frozen=True, eq=False)
class Lookup:
    """A voxel grid over the bounding box whose cells hold the index of the nearest point.

    Built once per field (a k-d tree query per cell), then a snap is an O(1) gather inside the
    compiled step. Positions are relative to the field's lower corner.
    """

    table: np.ndarray  # [nx * ny * nz] int32
    shape: np.ndarray  # [3] int32
    cell: np.ndarray  # [3] float64, cell edge per axis

    def query(self, rel_pos: np.ndarray) -> np.ndarray:
        """Numpy twin of the JAX lookup in the plume environment (for analysis code)."""
        ijk = np.clip(np.floor(rel_pos / self.cell).astype(np.int64), 0, self.shape - 1)
        flat = (ijk[..., 0] * self.shape[1] + ijk[..., 1]) * self.shape[2] + ijk[..., 2]
        return self.table[flat]


def _suspect(points, where, otherwise: str) -> str:
    """Why a box is too large: the point far from all others, named (an outlier: farther from
    the median point than 100 times the typical point is), else ``otherwise``."""
    gap = np.abs(points - np.median(points, axis=0)).max(axis=1)
    k = int(np.argmax(gap))
    if not gap[k] > 100 * np.median(gap):
        return otherwise
    at = ", ".join(f"{v:.6g}" for v in points[k])
    return f"is {where(k)} at ({at}) an outlier?"


def _check_scale(points, where) -> None:
    with np.errstate(over="ignore", invalid="ignore"):  # a span past float64's largest
        extent = points.max(axis=0) - points.min(axis=0)
    if not (np.isfinite(extent).all() and extent.max() <= MAX_SCALE):
        raise FieldError(
            f"coordinates span [{', '.join(f'{e:.3g}' for e in extent)}], more than the "
            f"compiled search's float32 positions hold (at most {MAX_SCALE:g} per axis); "
            f"{_suspect(points, where, 'rescale the coordinates')}")


def _distinct(points, conc, where):
    """``None`` when every point is distinct, else the indices to keep (the first of points
    given twice with the same reading); refused: one place with two readings, or two points
    that only float32 positions relative to the lower corner (the compiled search's) confuse."""
    rel = (points - points.min(axis=0)).astype(np.float32)
    order = np.lexsort(rel.T[::-1])
    rs = rel[order]
    same = np.flatnonzero((rs[1:] == rs[:-1]).all(axis=1))
    if len(same) == 0:
        return None
    a, b = order[same], order[same + 1]
    exact = (points[a] == points[b]).all(axis=1)
    clash = np.flatnonzero(~exact | (conc[a] != conc[b]))
    if len(clash):
        i, j = sorted((int(a[clash[0]]), int(b[clash[0]])))
        at = ", ".join(f"{v:.9g}" for v in points[i])
        if exact[clash[0]]:
            raise FieldError(f"{where(i)} and {where(j)} are one place ({at}) with different "
                             f"readings ({conc[i]:.6g} and {conc[j]:.6g})")
        raise FieldError(f"{where(i)} ({at}) and {where(j)} are distinct but the compiled "
                         "search's float32 positions cannot tell them apart (coordinates far "
                         "from their lower corner, or too close together)")
    drop = np.zeros(len(points), bool)
    drop[np.maximum(a, b)] = True  # the later of each pair (chains drop all but the first)
    return np.flatnonzero(~drop)


def lookup_dims(extent, active, edge: float, max_cells: int) -> tuple[list[int], float]:
    """The lookup's cells per axis and their edge: ``edge`` coarsened until at most
    ``max_cells`` cells cover ``extent`` (Python integers: a product of numpy int64 wraps round
    for a huge box)."""
    while True:
        dims = [int(np.floor(extent[ax] / edge)) + 1 if ax in active else 1 for ax in range(3)]
        if dims[0] * dims[1] * dims[2] <= max_cells:
            return dims, edge
        edge *= 1.25


def build_lookup(fld: Field, cell: float | None = None, max_cells: int = LOOKUP_CELLS) -> Lookup:
    """Cells of edge ``spacing / 2`` by default (coarsened so at most ``max_cells`` exist).

    A cell holds the point nearest to its centre, so a snap is exact up to one cell diagonal;
    on a regular grid whose moves are whole grid steps it is exact.
    """
    extent = fld.extent
    active = list(fld.active_axes)
    edge = float(cell) if cell else fld.spacing / 2.0
    if edge <= 0:
        raise FieldError("lookup cell size must be positive")
    dims, edge = lookup_dims(extent, active, edge, max_cells)
    shape = np.asarray(dims, dtype=np.int64)
    cells = np.full(3, edge)
    axes = [
        (np.arange(shape[i]) + 0.5) * cells[i] if i in active else np.zeros(1) for i in range(3)
    ]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    _, idx = fld.tree.query(centres + fld.lower)
    return Lookup(table=idx.astype(np.int32), shape=shape.astype(np.int32), cell=cells)
