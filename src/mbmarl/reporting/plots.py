"""Figures. Every writer goes through :func:`save_figure`, which writes atomically."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mbmarl.artifacts.folders import atomic_file, check_file_out  # noqa: E402
from mbmarl.support.errors import InputError  # noqa: E402

FORMATS = (".png", ".pdf", ".svg")
MAX_SLICES = 32  # panels of one field figure (4.2 inches each: wider is no figure to read)


def check_slices(n) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SLICES:
        raise InputError(f"--slices must be a whole number in 1..{MAX_SLICES}, got {n!r}")


def check_figure_out(out) -> None:
    """Fail before any work if ``out`` cannot be a figure: its format, a folder in its place,
    a folder above it that cannot be made (an existing figure is replaced)."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise InputError(f"{out}: figure must be .png, .pdf or .svg")
    check_file_out(out, overwrite=True)


def save_figure(fig, out) -> Path:
    """Write ``fig`` to ``out`` atomically, through a new, unique temporary file beside it."""
    out = Path(out)
    try:
        check_figure_out(out)
        with atomic_file(out, overwrite=True) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight", format=out.suffix[1:].lower())
    finally:
        plt.close(fig)
    return out


def _slice_levels(fld, n_slices):
    z = np.unique(fld.points[:, 2])
    if len(z) <= n_slices:
        return z
    pick = np.linspace(0, len(z) - 1, n_slices).round().astype(int)
    return z[pick]


def _log_rel(c, vmax):
    return np.log10(np.maximum(c / vmax, 1e-4))


def _shade(ax, xy, values):
    """Colour a slice from point values: Gouraud triangles (regular or irregular points)."""
    kw = dict(cmap="viridis", vmin=-4, vmax=0)
    try:
        return ax.tripcolor(xy[:, 0], xy[:, 1], values, shading="gouraud", **kw)
    except (ValueError, RuntimeError):  # fewer than 3 points or all collinear
        return ax.scatter(xy[:, 0], xy[:, 1], c=values, s=12, **kw)


def _scatter_slice(ax, fld, mask, vmax):
    sc = _shade(ax, fld.points[mask][:, :2], _log_rel(fld.conc[mask], vmax))
    ax.set_aspect("equal")
    return sc


def plot_field(fld, out, maxima=(), n_slices=4, trajectories=None, title=None):
    """Horizontal slices (log concentration), the source (red star), local maxima (white x),
    and optionally searcher trajectories ``[(positions [T, 3], success), ...]`` on top."""
    check_slices(n_slices)
    levels = _slice_levels(fld, n_slices)
    z_all = fld.points[:, 2]
    src, vmax = fld.source, fld.max_concentration
    fig, axes = plt.subplots(1, len(levels), figsize=(4.2 * len(levels), 4.2), squeeze=False)
    half = (levels[1] - levels[0]) / 2 if len(levels) > 1 else np.inf
    for ax, z in zip(axes[0], levels, strict=True):
        mask = np.isclose(z_all, z)
        sc = _scatter_slice(ax, fld, mask, vmax)
        near = lambda p, z=z: np.abs(p[..., 2] - z) <= max(half, 1e-9)
        if maxima is not None and len(maxima):
            m = fld.points[np.asarray(maxima)]
            m = m[near(m)]
            ax.scatter(m[:, 0], m[:, 1], marker="x", c="white", s=40, label="local maxima")
        if near(src):
            ax.scatter([src[0]], [src[1]], marker="*", c="red", s=160, label="source")
        for traj, ok in trajectories or []:
            ax.plot(traj[:, 0], traj[:, 1], lw=0.7, alpha=0.7, c="tab:orange" if ok else "0.8")
        ax.set_title(f"z = {z:.3g}")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.colorbar(sc, ax=axes[0].tolist(), label="log10(c / max)", shrink=0.8)
    handles, labels = axes[0][0].get_legend_handles_labels()
    for ax in axes[0][1:]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="upper right")
    fig.suptitle(title or fld.name)
    return save_figure(fig, out)


def plot_trajectories(fld, trajectories, out, title=None, belief=None):
    """Top view: maximum concentration over depth, with each searcher's path (x, y).

    ``trajectories``: ``[(positions [T, 3], success), ...]`` in the field's coordinates.
    ``belief``: ``(cells [C, 3] in the field's coordinates, probabilities [C], label)``, drawn
    as contours of its top view (summed over depth) over the field."""
    fig, ax = plt.subplots(figsize=(6.5, 6))
    xy = np.round(fld.points[:, :2], 9)
    keys, inv = np.unique(xy, axis=0, return_inverse=True)
    top = np.zeros(len(keys))
    np.maximum.at(top, inv.reshape(-1), fld.conc)
    sc = _shade(ax, keys, _log_rel(top, fld.max_concentration))
    for traj, ok in trajectories:
        ax.plot(traj[:, 0], traj[:, 1], lw=0.8, alpha=0.8, c="tab:orange" if ok else "0.85")
        ax.scatter([traj[0, 0]], [traj[0, 1]], s=8, c="tab:orange" if ok else "0.85")
    if belief is not None:
        _belief_contours(ax, *belief)
    ax.scatter([fld.source[0]], [fld.source[1]], marker="*", c="red", s=200, label="source")
    ax.plot([], [], c="tab:orange", label="found the source")
    ax.plot([], [], c="0.85", label="did not")
    ax.legend(loc="upper right")
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    fig.colorbar(sc, ax=ax, label="log10(max over z of c / max)", shrink=0.8)
    ax.set_title(title or fld.name)
    return save_figure(fig, out)


def _belief_contours(ax, cells, probs, label):
    xs, ys = np.unique(cells[:, 0]), np.unique(cells[:, 1])
    grid = np.zeros((len(ys), len(xs)))
    np.add.at(grid, (np.searchsorted(ys, cells[:, 1]), np.searchsorted(xs, cells[:, 0])), probs)
    if len(xs) < 2 or len(ys) < 2 or grid.max() <= 0:
        return
    levels = grid.max() * np.array([0.05, 0.25, 0.5, 0.9])
    ax.contour(xs, ys, grid, levels=levels, colors="tab:blue", linewidths=0.9)
    ax.plot([], [], c="tab:blue", label=label)
    ax.scatter(*cells[np.argmax(probs), :2], marker="x", c="tab:blue", s=60)


def plot_action_distributions(dist, action_names, out, title=None):
    """Fig. 4(a): grouped bars, one group per action, one bar per behavior."""
    dist = np.asarray(dist)
    n, a = dist.shape
    fig, ax = plt.subplots(figsize=(1.2 * a + 2, 3.8))
    width = 0.8 / n
    for i in range(n):
        ax.bar(np.arange(a) + (i - (n - 1) / 2) * width, dist[i], width, label=f"behavior {i + 1}")
    ax.set_xticks(np.arange(a), action_names)
    ax.set_ylabel("fraction of states")
    ax.set_xlabel("action")
    ax.legend()
    ax.set_title(title or "action distribution of each behavior")
    return save_figure(fig, out)


def plot_curves(curves: dict, out, ylabel: str, title: str, window: int = 10):
    """Per-episode curves ``{label: [seeds, episodes]}``: mean over seeds with a 95 % t band,
    smoothed by a trailing ``window``-episode moving average."""
    from mbmarl.core.metrics import mean_ci, smooth

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for label, values in curves.items():
        values = smooth(np.atleast_2d(np.asarray(values, dtype=float)), window)
        mean, half = mean_ci(values, axis=0)
        x = np.arange(1, len(mean) + 1)
        ax.plot(x, mean, label=label)
        ax.fill_between(x, mean - half, mean + half, alpha=0.2)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"{ylabel}\n({window}-episode moving average)" if window > 1 else ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, out)
