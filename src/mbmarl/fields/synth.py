"""Synthetic fields: the default underwater gas leak (unsteady puffs) and a smooth reference.

Why puffs: a steady advection-diffusion solution in an incompressible flow has the source as its
only local maximum (maximum principle), whatever the eddies, so it cannot show the local optima
the paper describes. Following Farrell et al. (2002), the leak releases puffs at a fixed rate; each
puff is carried by the current (with depth shear and a slow meander), by a few drifting
Lamb-Oseen eddies and by large-scale turbulence (a random walk), rises slowly (gas), and grows by
small-scale turbulent diffusion. The field is a short time average of the puff sum at the end of
the simulation, read through a sensor detection threshold. Eddies trap puffs and the meander
detaches blobs from the plume: local maxima away from the source; everything off the plume reads
zero: sparsity.
"""

from __future__ import annotations

from dataclasses import asdict
from functools import lru_cache

import numpy as np

from mbmarl.fields.field import Field
from mbmarl.fields.plume_config import PlumeConfig
from mbmarl.support.errors import InputError


def grid_points(extent, spacing) -> tuple[np.ndarray, list[np.ndarray]]:
    axes = [np.arange(0.0, e + 1e-9, spacing) if e > 0 else np.zeros(1) for e in extent]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1), axes


def _velocity(pos, t, eddies, cfg: PlumeConfig):
    z = np.clip(pos[:, 2] / max(cfg.extent[2], 1e-9), 0.0, 1.0)
    speed = cfg.current * (cfg.shear_bottom + (1.0 - cfg.shear_bottom) * z)
    heading = cfg.current_heading + cfg.meander_amplitude * np.sin(
        2 * np.pi * t / cfg.meander_period
    )
    vel = np.zeros_like(pos)
    vel[:, 0] = speed * np.cos(heading)
    vel[:, 1] = speed * np.sin(heading)
    vel[:, 2] = cfg.rise_speed
    for cx, cy, gamma, core in eddies(t):
        dx, dy = pos[:, 0] - cx, pos[:, 1] - cy
        r2 = dx * dx + dy * dy + 1e-9
        utheta_over_r = gamma / (2 * np.pi * r2) * (1.0 - np.exp(-r2 / core**2))
        vel[:, 0] += -utheta_over_r * dy
        vel[:, 1] += utheta_over_r * dx
    return vel


def simulate_puffs(cfg: PlumeConfig):
    """Return snapshots [(centres [P,3], sigmas [P]), ...] over the averaging window."""
    rng = np.random.default_rng(cfg.seed)
    ext = np.asarray(cfg.extent, dtype=np.float64)
    n_e = cfg.n_eddies
    e0 = rng.uniform([0.2 * ext[0], 0.1 * ext[1]], [1.0 * ext[0], 0.9 * ext[1]], size=(n_e, 2))
    e_gamma = rng.uniform(0.4, 1.0, n_e) * cfg.eddy_circulation * rng.choice([-1.0, 1.0], n_e)
    e_core = rng.uniform(*cfg.eddy_core, n_e)
    drift = (
        cfg.eddy_drift
        * cfg.current
        * np.array([np.cos(cfg.current_heading), np.sin(cfg.current_heading)])
    )

    def eddies(t):
        centres = e0 + drift * t
        return [(c[0], c[1], g, r) for c, g, r in zip(centres, e_gamma, e_core, strict=True)]

    n_steps = int(round(cfg.duration / cfg.dt))
    n_puffs = int(cfg.duration // cfg.release_interval) + 1
    release_t = np.arange(n_puffs) * cfg.release_interval
    pos = np.tile(np.asarray(cfg.source, dtype=np.float64), (n_puffs, 1))
    kick = np.sqrt(2 * cfg.turbulence * cfg.dt)
    snap_times = set(
        np.round(
            np.linspace(cfg.duration - cfg.average_window, cfg.duration, cfg.average_snapshots)
            / cfg.dt
        )
        .astype(int)
        .tolist()
    )
    snapshots = []
    for k in range(n_steps + 1):
        t = k * cfg.dt
        alive = release_t <= t
        if k in snap_times:
            age = t - release_t[alive]
            sigma = np.sqrt(cfg.puff_sigma0**2 + 2 * cfg.diffusivity * age)
            snapshots.append((pos[alive].copy(), sigma))
        if k == n_steps:
            break
        p = pos[alive]
        # midpoint rule: eddies make forward Euler spiral outwards
        mid = p + 0.5 * cfg.dt * _velocity(p, t, eddies, cfg)
        p = p + cfg.dt * _velocity(mid, t + 0.5 * cfg.dt, eddies, cfg)
        p = p + kick * rng.standard_normal(p.shape)
        # seabed and surface reflect the gas
        if ext[2] > 0:
            p[:, 2] = np.abs(p[:, 2])
            p[:, 2] = ext[2] - np.abs(ext[2] - p[:, 2])
        pos[alive] = p
    return snapshots


def puff_concentration(axes, snapshots, block=2048) -> np.ndarray:
    """Time-averaged puff sum on the grid spanned by ``axes`` (x, y, z), flattened as
    :func:`grid_points`. A Gaussian puff is separable, so the sum is a matrix product."""
    centres = np.concatenate([c for c, _ in snapshots])
    sigma = np.concatenate([s for _, s in snapshots])
    weight = (2 * np.pi * sigma**2) ** -1.5 / len(snapshots)
    nx, ny, nz = (len(a) for a in axes)
    out = np.zeros((nx * ny, nz))
    for s in range(0, len(sigma), block):
        sl = slice(s, s + block)
        g = [
            np.exp(-((ax[:, None] - centres[None, sl, i]) ** 2) / (2 * sigma[sl] ** 2))
            for i, ax in enumerate(axes)
        ]
        gxy = (g[0][:, None, :] * g[1][None, :, :]).reshape(nx * ny, -1)
        out += gxy @ (g[2] * weight[sl]).T
    return out.reshape(-1)


MAX_PUFF_STEPS = 10_000_000  # duration / dt (the default field takes 900)


def check_plume_size(cfg: PlumeConfig, block: int = 2048) -> None:
    """Refuse, before any work, a plume whose grid, time steps or puffs cannot fit: the grid's
    point count against the field limit, then the memory the puff sum needs."""
    from mbmarl.fields.field import MAX_POINTS
    from mbmarl.settings.limits import check_memory

    dims = [float(np.floor(e / cfg.spacing)) + 1 if e > 0 else 1.0 for e in cfg.extent]
    points = dims[0] * dims[1] * dims[2]
    if points > MAX_POINTS:
        raise InputError(f"a plume grid of extent {list(cfg.extent)} at spacing {cfg.spacing:g} "
                          f"has {points:.3g} points, more than a field may have ({MAX_POINTS:,})")
    steps = cfg.duration / cfg.dt
    if steps > MAX_PUFF_STEPS:
        raise InputError(f"a plume of duration {cfg.duration:g} s at dt {cfg.dt:g} s takes "
                          f"{steps:.3g} steps, more than {MAX_PUFF_STEPS:,}")
    puffs = (cfg.duration // cfg.release_interval + 1) * cfg.average_snapshots
    need = 8.0 * (dims[0] * dims[1] * min(block, puffs) * 2 + points * 6 + puffs * 8
                  + block * sum(dims))
    check_memory(need, f"a plume of {points:,.0f} points and {puffs:,.0f} puff snapshots")


def generate_plume(cfg: PlumeConfig | None = None) -> Field:
    """The synthetic gas leak; deterministic for ``cfg.seed``. Concentrations scaled to max 1."""
    cfg = cfg or PlumeConfig()
    cfg.validate()
    check_plume_size(cfg)
    points, axes = grid_points(cfg.extent, cfg.spacing)
    conc = puff_concentration(axes, simulate_puffs(cfg))
    if conc.max() <= 0:
        raise InputError("the plume left the box: no point has a positive concentration")
    conc = conc / conc.max()
    conc[conc < cfg.threshold] = 0.0
    meta = {"generator": "puff-plume", "config": asdict(cfg), "release": list(cfg.source)}
    return Field.from_arrays(points, conc, name=f"plume-seed{cfg.seed}", meta=meta)


def steady_plume(
    extent=(60.0, 60.0, 12.0),
    spacing=2.0,
    source=(12.0, 30.0, 6.0),
    current=0.1,
    diffusivity=1.0,
) -> Field:
    """Steady advection-diffusion from a point source in a uniform current (+x).

    c = exp(-U (r - x') / 2D) / (4 pi D r), r = |x - x_s|: one smooth maximum at the source, the
    control case on which a fair gradient ascent must succeed.
    """
    if not all(0 <= s <= e for s, e in zip(source, extent, strict=True)):
        raise InputError(f"source {source} lies outside the box {extent}")
    points, _ = grid_points(extent, spacing)
    d = points - np.asarray(source, dtype=np.float64)
    r = np.maximum(np.linalg.norm(d, axis=1), 0.5 * spacing)
    conc = np.exp(-current * (r - d[:, 0]) / (2 * diffusivity)) / (4 * np.pi * diffusivity * r)
    return Field.from_arrays(
        points,
        conc / conc.max(),
        name="steady-plume",
        # the physics a model-based searcher may know (never the source)
        meta={"generator": "steady-advection-diffusion", "current": float(current),
              "diffusivity": float(diffusivity)},
    )


@lru_cache(maxsize=4)
def default_field(seed: int = 0) -> Field:
    """The built-in default field: :class:`PlumeConfig` defaults, regenerated from the package."""
    return generate_plume(PlumeConfig(seed=seed))
