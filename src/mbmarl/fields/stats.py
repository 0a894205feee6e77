"""Field statistics: sparsity, and the local maxima that trap a move-by-move searcher."""

from __future__ import annotations

import numpy as np

from mbmarl.fields.field import Field, Lookup, build_lookup

NEAR_ZERO = 1e-3  # relative to the maximum
LOCAL_MAX_MIN = 1e-2  # local maxima counted when above this fraction of the maximum


def move_neighbours(fld: Field, step: float | None = None, lookup: Lookup | None = None):
    """``[N, A]`` index of the point each move of the plume environment leads to from each point."""
    lookup = lookup or build_lookup(fld)
    step = fld.spacing if step is None else step
    rel = fld.points - fld.lower
    out = []
    for ax in fld.active_axes:
        for sign in (1.0, -1.0):
            want = rel.copy()
            want[:, ax] += sign * step
            out.append(lookup.query(np.clip(want, 0.0, fld.extent)))
    return np.stack(out, axis=1)


def local_maxima(fld: Field, step=None, lookup=None, min_fraction=LOCAL_MAX_MIN) -> np.ndarray:
    """Points whose concentration is above ``min_fraction`` of the maximum and strictly above
    every other point one move away: where a move-by-move gradient ascent stops climbing."""
    nb = move_neighbours(fld, step, lookup)
    c = fld.conc
    other = nb != np.arange(fld.n)[:, None]
    higher_or_equal = np.where(other, c[nb] >= c[:, None], False)
    is_max = ~higher_or_equal.any(axis=1) & (c >= min_fraction * fld.max_concentration)
    return np.flatnonzero(is_max)


def field_stats(fld: Field, step=None, detection_range=None) -> dict:
    """The numbers of ``mbmarl field stats``. Local maxima within the detection range of the
    source are the source itself and are not counted."""
    det = 2.0 * fld.spacing if detection_range is None else detection_range
    maxima = local_maxima(fld, step)
    away = np.linalg.norm(fld.points[maxima] - fld.source, axis=1) > det
    m = maxima[away]
    order = np.argsort(-fld.conc[m])
    m = m[order]
    return {
        "points": int(fld.n),
        "bounds": fld.bounds(),
        "spacing": fld.spacing,
        "source": fld.source.tolist(),
        "max_concentration": fld.max_concentration,
        "near_zero_fraction": float((fld.conc < NEAR_ZERO * fld.max_concentration).mean()),
        "local_maxima": int(len(m)),
        "local_maxima_points": [
            {
                "position": fld.points[i].tolist(),
                "relative_concentration": float(fld.conc[i] / fld.max_concentration),
            }
            for i in m[:50]
        ],
    }
