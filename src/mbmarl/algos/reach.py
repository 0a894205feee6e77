"""How many moves a searcher needs from each field point to each belief cell: shortest paths
on the graph of where the environment's moves land.

On a regular grid whose step is the spacing this is the Manhattan distance in steps, the D
of space-aware infotaxis. On an irregular point cloud (a user's survey) a move may land back
on the point it left or beside its target, so a direction can be closed from one point and
open from the next; a searcher that counts Manhattan steps walks into such a point and,
finding every way forward closed, stays (the trap that held every controller on survey-c).
The graph is the map and the robot's motion, both of which a user has; it knows nothing of
the plume. Built once per controller in numpy, capped at 255 moves (a cell not reachable
counts as 255) and stored as uint8.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.envs.plume import land
from mbmarl.support.errors import InputError

MAX_BYTES = 256 * 2**20  # the table is a constant of the compiled search


def landings(env) -> np.ndarray:
    """``[N, A]``: the point each move from each point lands on, by the environment's own
    rule (:func:`mbmarl.envs.plume.land`), evaluated now even inside a trace."""
    with jax.ensure_compile_time_eval():
        params = env.default_params()
        n, a = len(env.field.points), env.num_actions
        new_idx, _ = land(params, jnp.arange(n)[:, None], jnp.arange(a)[None, :],
                          env.wall == "stay")
        return np.asarray(new_idx)


def table_bytes(points: int, cells: int) -> int:
    return points * cells


def moves_to_cells(env, cells: np.ndarray) -> np.ndarray:
    """``[N, C]`` uint8: moves from every field point to the point nearest each cell
    (``cells [3, C]`` relative to the field's lower corner)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    fld = env.field
    n, c = len(fld.points), cells.shape[1]
    if table_bytes(n, c) > MAX_BYTES:
        raise InputError(f"infotaxis: moves from {n:,} points to {c:,} cells need "
                          f"{table_bytes(n, c) / 2**20:,.0f} MiB (limit "
                          f"{MAX_BYTES / 2**20:.0f}); raise infotaxis.belief_coarsening or "
                          "set infotaxis.distance=manhattan")
    land = landings(env)
    rows = np.repeat(np.arange(n), land.shape[1])
    keep = land.ravel() != rows  # a move that lands back is no edge
    graph = csr_matrix((np.ones(keep.sum()), (land.ravel()[keep], rows[keep])), shape=(n, n))
    _, anchor = fld.tree.query(cells.T + fld.lower)
    # the graph is reversed, so paths from each anchor are paths to it
    out = np.empty((n, c), np.uint8)
    for lo in range(0, c, 256):  # [256, N] float64 at a time
        d = shortest_path(graph, directed=True, unweighted=True, indices=anchor[lo:lo + 256])
        out[:, lo:lo + 256] = np.minimum(np.nan_to_num(d, posinf=255.0), 255.0).T
    return out
