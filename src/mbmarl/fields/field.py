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
MAX_RESOLVED_CELLS = 1e12  # cells of the field's own spacing its box may hold (see below)


@dataclass(frozen=True, eq=False)
class Field:
    """Points ``[N, 3]`` (any units, any offset) with concentrations ``[N]`` (>= 0)."""

    points: np.ndarray
    conc: np.ndarray
    name: str = "field"
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_arrays(cls, points, conc, name="field", meta=None) -> Field:
        """Validate and build; every problem raises :class:`FieldError` naming it."""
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
        if len(np.unique(points, axis=0)) < 2:
            raise FieldError("all points coincide")
        if np.all(conc == conc[0]):
            raise FieldError(f"all concentrations are equal ({conc[0]:.6g}): nothing to search")
        fld = cls(points=points, conc=conc, name=name, meta=dict(meta or {}))
        fld.check_extent()
        return fld

    def check_extent(self) -> None:
        """Refuse a box absurdly large for the spacing of its points (an outlier coordinate:
        one point at 1e15 among points a metre apart). The lookup grid covers the whole box,
        so it would either need more cells than any memory holds or cells so coarse that
        every snap lands on the same few points."""
        spacing = self.spacing
        ext = self.extent
        cells = 1.0
        for ax in self.active_axes:
            cells *= float(ext[ax]) / spacing + 1.0
        if cells > MAX_RESOLVED_CELLS:
            raise FieldError(
                f"coordinates span [{', '.join(f'{e:.3g}' for e in ext)}] but neighbouring points "
                f"lie {spacing:.3g} apart: a grid at that resolution would need {cells:.3g} "
                f"cells (limit {MAX_RESOLVED_CELLS:.0e}); is a coordinate an outlier?")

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


def build_lookup(fld: Field, cell: float | None = None, max_cells: int = 4_000_000) -> Lookup:
    """Cells of edge ``spacing / 2`` by default (coarsened so at most ``max_cells`` exist).

    A cell holds the point nearest to its centre, so a snap is exact up to one cell diagonal;
    on a regular grid whose moves are whole grid steps it is exact.
    """
    extent = fld.extent
    active = list(fld.active_axes)
    edge = float(cell) if cell else fld.spacing / 2.0
    if edge <= 0:
        raise FieldError("lookup cell size must be positive")
    while True:  # Python integers: a product of numpy int64 wraps round for a huge box
        dims = [int(np.floor(extent[ax] / edge)) + 1 if ax in active else 1 for ax in range(3)]
        if dims[0] * dims[1] * dims[2] <= max_cells:
            break
        edge *= 1.25
    shape = np.asarray(dims, dtype=np.int64)
    cells = np.full(3, edge)
    axes = [
        (np.arange(shape[i]) + 0.5) * cells[i] if i in active else np.zeros(1) for i in range(3)
    ]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    _, idx = fld.tree.query(centres + fld.lower)
    return Lookup(table=idx.astype(np.int32), shape=shape.astype(np.int32), cell=cells)
