"""The field experiment (Sect. III-C): two regions of equal prior, one value field v = v_b + v_g.

A flat 2D area (a parking lot, metres). Each region is a disc and the source of a value field
that grows closer to it: v_k = A_k exp(-max(d_k - R_k, 0) / L), flat inside the disc. The target
lies in the blue region; the agent does not know it. The green field is stronger (A_g > A_b), so
both discs are local maxima of v and an agent that starts near green and follows v stays there.

The environment is the plume environment (same interface, observations and rewards) on this
field, single agent, with success = reaching the blue disc (the target is the blue centre and
the detection range its radius). Scenarios: start near blue or near green (uniform in a disc of
``start_radius`` around the scenario's start point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mbmarl.envs.plume import PlumeEnv
from mbmarl.fields.field import Field
from mbmarl.fields.synth import grid_points
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError


@dataclass(frozen=True)
class TwoRegionConfig:
    extent: tuple[float, float] = (100.0, 60.0)
    spacing: float = 1.0
    blue: tuple[float, float] = (78.0, 30.0)
    green: tuple[float, float] = (22.0, 30.0)
    radius: float = 6.0
    strength_blue: float = 1.0
    strength_green: float = 1.5
    length: float = 15.0
    start_near_blue: tuple[float, float] = (62.0, 50.0)
    start_near_green: tuple[float, float] = (38.0, 50.0)
    start_radius: float = 4.0


def two_region_field(cfg: TwoRegionConfig | None = None) -> Field:
    cfg = cfg or TwoRegionConfig()
    points, _ = grid_points((*cfg.extent, 0.0), cfg.spacing)

    def value(centre, strength):
        d = np.linalg.norm(points[:, :2] - np.asarray(centre), axis=1)
        return strength * np.exp(-np.maximum(d - cfg.radius, 0.0) / cfg.length)

    v = value(cfg.blue, cfg.strength_blue) + value(cfg.green, cfg.strength_green)
    return Field.from_arrays(points, v, name="two-region", meta={"generator": "two-region"})


def make_two_region_env(
    scenario: str = "green", cfg: TwoRegionConfig | None = None, max_steps: int = MAX_STEPS
) -> PlumeEnv:
    cfg = cfg or TwoRegionConfig()
    starts = {"blue": cfg.start_near_blue, "green": cfg.start_near_green}
    if scenario not in starts:
        raise InputError(f"unknown scenario {scenario!r} (use 'blue' or 'green')")
    fld = two_region_field(cfg)
    return PlumeEnv(
        fld,
        num_agents=1,
        max_steps=max_steps,
        target=(*cfg.blue, 0.0),
        detection_range=cfg.radius,
        start_center=(*starts[scenario], 0.0),
        start_radius=cfg.start_radius,
    )
