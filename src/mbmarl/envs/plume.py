"""Environment 1: plume source search on a 3D point field (the paper's underwater gas leak).

State of an agent: the index of the field point it sits on. Observation: (x, y, z, c) of that
point, x/y/z in the field's units measured from the field's lower corner (so float32 keeps full
precision for offset coordinates such as UTM metres).

Choices the paper leaves open (also in docs/worlds.md):
- moves are +-step along each axis the field extends along (6 in 3D, 4 on a flat field),
  ``step_size`` defaults to the field spacing (median nearest-neighbour distance);
- after a move the agent snaps to the nearest field point (O(1) lookup table, see fields.field);
- a move whose target leaves the bounding box gives -100 and the agent "will go back into the
  boundary". The paper does not say where to; ``wall`` picks the reading:
  ``"clip"`` (default, the rule of every result before 0.3): the target is clipped to the box
  and snapped, so the agent ends on the nearest point at the wall, a point a memoryless policy
  may never have seen, from which the same move leaves again (a -100-per-step trap);
  ``"stay"``: the agent stays on the point it moved from, so any repetition is its own choice
  from a state it knows;
- the source is found when the target point (default: the highest-concentration point) lies
  within ``detection_range`` (default 2 x spacing) of the agent's point: +100 and that agent is
  done. Otherwise +5 if the concentration rose, -5 if it fell or stayed equal.
  Priority: found > out of bounds > concentration change;
- start positions: uniform over the field points within ``start_radius`` of ``start_center``
  (default: the whole field), excluding points from which the source is already detected.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.envs.base import MultiAgentEnv
from mbmarl.fields.field import Field, Lookup, build_lookup
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError

_UNIT = np.eye(3)
WALLS = ("clip", "stay")  # what a move out of the box does; see the module docstring


def check_wall(wall: str) -> None:
    if wall not in WALLS:
        raise InputError(f"unknown wall rule {wall!r} (choose from {', '.join(WALLS)})")


MIN_STEP = 1e-3  # of the field's spacing: a shorter move snaps back to the point it left


def check_scales(fld: Field, step: float, detection: float) -> None:
    """A step and a detection range the compiled search can use on ``fld``: finite; a step
    at least 1/1000 of the spacing and at least what float32 positions resolve at the box's
    far side (a shorter one never moves), at most the box's diagonal (a longer one always
    leaves it), as is the detection range (>= 0; a longer one sees the source from anywhere)."""
    diag = float(np.linalg.norm(fld.extent))
    # the float32 spacing at the largest coordinate relative to the lower corner
    ulp = float(np.spacing(np.float32(fld.extent.max())))
    low = max(MIN_STEP * fld.spacing, ulp)
    if not (np.isfinite(step) and low <= step <= diag):
        raise InputError(f"step_size must lie in [{low:.3g}, {diag:.3g}] on field "
                          f"{fld.name!r} (at least 1/1000 of its spacing {fld.spacing:.3g} and "
                          f"what float32 positions resolve across its box, at most the box's "
                          f"diagonal), got {step:g}")
    if not (np.isfinite(detection) and 0 <= detection <= diag):
        raise InputError(f"detection_range must lie in [0, {diag:.3g}] on field {fld.name!r} "
                          f"(at most its box's diagonal), got {detection:g}")


class PlumeParams(NamedTuple):
    points: jax.Array  # [N, 3] relative to the field's lower corner
    conc: jax.Array  # [N]
    table: jax.Array  # [cells] nearest-point index per lookup cell
    lut_shape: jax.Array  # [3]
    cell: jax.Array  # [3]
    upper: jax.Array  # [3] box is [0, upper]
    moves: jax.Array  # [A, 3] unit directions
    step_size: jax.Array
    detection_range: jax.Array
    target: jax.Array  # [3]
    start_indices: jax.Array  # [K] the points an agent may start on
    max_steps: jax.Array
    reward_up: jax.Array
    reward_down: jax.Array
    reward_out: jax.Array
    reward_found: jax.Array


def snap(params: PlumeParams, rel_pos):
    ijk = jnp.floor(rel_pos / params.cell).astype(jnp.int32)
    ijk = jnp.clip(ijk, 0, params.lut_shape - 1)
    flat = (ijk[..., 0] * params.lut_shape[1] + ijk[..., 1]) * params.lut_shape[2] + ijk[..., 2]
    return params.table[flat]


def land(params: PlumeParams, idx, actions, stay: bool = False, snap_to=snap):
    """``(new point, left the box)`` of each move ``actions`` from point ``idx`` (broadcast):
    the rule of :meth:`PlumeEnv.step`, also what a planner needs to know where a move lands.
    ``snap_to(params, rel_pos)`` finds the point a position lands on (a bank's snaps within
    the episode's field)."""
    want = params.points[idx] + params.moves[actions] * params.step_size
    tol = 1e-4 * params.step_size
    out = jnp.any((want < -tol) | (want > params.upper + tol), axis=-1)
    new_idx = snap_to(params, jnp.clip(want, 0.0, params.upper))
    return (jnp.where(out, idx, new_idx) if stay else new_idx), out


def move_rewards(params, found, out, rose):
    """The reward of a move: found > out of the box > the reading rose (else it fell or stayed)."""
    return jnp.where(
        found,
        params.reward_found,
        jnp.where(out, params.reward_out, jnp.where(rose, params.reward_up, params.reward_down)),
    )


class PlumeEnv(MultiAgentEnv):
    name = "plume"
    obs_dim = 4

    def __init__(
        self,
        fld: Field,
        num_agents: int = 4,
        *,
        step_size: float | None = None,
        detection_range: float | None = None,
        max_steps: int = MAX_STEPS,
        target=None,
        start_center=None,
        start_radius: float = np.inf,
        lookup: Lookup | None = None,
        wall: str = "clip",
    ):
        if num_agents < 1:
            raise InputError(f"num_agents must be >= 1, got {num_agents}")
        if max_steps < 1:
            raise InputError(f"max_steps must be >= 1, got {max_steps}")
        check_wall(wall)
        self.wall = wall
        self.field = fld
        self.num_agents = int(num_agents)
        self.axes = fld.active_axes
        self.num_actions = 2 * len(self.axes)
        self.action_names = [f"{sign}{'xyz'[a]}" for a in self.axes for sign in "+-"]
        self.step_size = float(step_size) if step_size is not None else fld.spacing
        self.detection_range = (
            float(detection_range) if detection_range is not None else 2.0 * fld.spacing
        )
        check_scales(fld, self.step_size, self.detection_range)
        self.max_steps = int(max_steps)
        self.target = np.asarray(fld.source if target is None else target, dtype=np.float64)
        self.start_center = np.asarray(
            fld.source if start_center is None else start_center, dtype=np.float64
        )
        self.start_radius = float(start_radius)
        self.lookup = lookup or build_lookup(fld)
        rel = fld.points - fld.lower
        start_ok = (np.linalg.norm(fld.points - self.start_center, axis=1) <= self.start_radius) & (
            np.linalg.norm(fld.points - self.target, axis=1) > self.detection_range
        )
        if not start_ok.any():
            raise InputError(
                "no field point is a valid start (start region empty or all in range)"
            )
        self.start_indices = np.flatnonzero(start_ok).astype(np.int32)
        self._rel_points = rel

    def default_params(self) -> PlumeParams:
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        lo = self.field.lower
        moves = np.concatenate([[_UNIT[a], -_UNIT[a]] for a in self.axes])
        return PlumeParams(
            points=f32(self._rel_points),
            conc=f32(self.field.conc),
            table=jnp.asarray(self.lookup.table, jnp.int32),
            lut_shape=jnp.asarray(self.lookup.shape, jnp.int32),
            cell=f32(self.lookup.cell),
            upper=f32(self.field.extent),
            moves=f32(moves),
            step_size=f32(self.step_size),
            detection_range=f32(self.detection_range),
            target=f32(self.target - lo),
            start_indices=jnp.asarray(self.start_indices),
            max_steps=jnp.asarray(self.max_steps, jnp.int32),
            reward_up=f32(5.0),
            reward_down=f32(-5.0),
            reward_out=f32(-100.0),
            reward_found=f32(100.0),
        )

    def _reset_agents(self, key, params):
        k = params.start_indices.shape[0]
        return params.start_indices[jax.random.randint(key, (self.num_agents,), 0, k)]

    def _move(self, key, idx, actions, params):
        new_idx, out = land(params, idx, actions, self.wall == "stay")
        gap = params.points[new_idx] - params.target
        found = (gap * gap).sum(-1) <= params.detection_range**2
        rose = params.conc[new_idx] > params.conc[idx]
        return new_idx, move_rewards(params, found, out, rose), found, jnp.zeros_like(found)

    def _obs(self, idx, params):
        return jnp.concatenate([params.points[idx], params.conc[idx][:, None]], axis=-1)

    def obs_scale(self) -> np.ndarray:
        """Divide observations by this before a network: box extent and maximum reading."""
        ext = np.where(self.field.extent > 0, self.field.extent, 1.0)
        return np.append(ext, self.field.max_concentration).astype(np.float32)

    def positions(self, state, params):
        """Agent positions relative to the field's lower corner (add ``field.lower`` for the
        field's own coordinates)."""
        return params.points[state.agent]
