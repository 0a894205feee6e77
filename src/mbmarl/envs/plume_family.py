"""The plume world over a bank of fields: each episode draws one field of the bank.

For a searcher trained on many plumes (a field family, :mod:`mbmarl.fields.family`). The fields
share one box; their points, readings and lookup tables are concatenated into flat arrays with
per-field offsets, so an agent's state is a point index into the whole bank and every field is
served by one compiled step (no recompiling per field, no per-step copy of a field's table).
Within a field the rules are :class:`mbmarl.envs.plume.PlumeEnv`'s exactly (moves, snapping,
walls, rewards, starts): the step on field f equals ``PlumeEnv(field f)``'s (tested).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.envs.base import MultiAgentEnv
from mbmarl.envs.plume import PlumeEnv, check_wall, land, move_rewards
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError


class BankAgents(NamedTuple):
    point: jax.Array  # [n] index into the bank's concatenated points
    field: jax.Array  # [n] the episode's field (the same for every agent)


class BankParams(NamedTuple):
    points: jax.Array  # [P, 3] every field's points, relative to the common lower corner
    conc: jax.Array  # [P]
    table: jax.Array  # [C] every field's lookup table, holding bank point indices
    table_offset: jax.Array  # [F]
    lut_shape: jax.Array  # [F, 3]
    cell: jax.Array  # [F, 3]
    upper: jax.Array  # [3] box is [0, upper]
    moves: jax.Array  # [A, 3]
    step_size: jax.Array
    detection_range: jax.Array
    target: jax.Array  # [F, 3]
    starts: jax.Array  # [S] bank point indices an agent may start on
    start_offset: jax.Array  # [F]
    start_count: jax.Array  # [F]
    max_steps: jax.Array
    reward_up: jax.Array
    reward_down: jax.Array
    reward_out: jax.Array
    reward_found: jax.Array


def bank_bytes(fields, max_cells: int = 4_000_000) -> float:
    """Memory the bank's arrays take (points, readings, lookup tables, starts), estimated
    before any table is built: a table has at most ``max_cells`` cells of 4 bytes."""
    points = sum(f.n for f in fields)
    cells = sum(min(max_cells, int(np.prod(np.floor(f.extent / (f.spacing / 2)) + 1)))
                for f in fields)
    return 4.0 * (points * 5 + cells)


class PlumeBankEnv(MultiAgentEnv):
    name = "plume-bank"
    obs_dim = 4

    def __init__(self, fields, num_agents: int = 4, *, step_size: float | None = None,
                 detection_range: float | None = None, max_steps: int = MAX_STEPS,
                 wall: str = "clip"):
        from mbmarl.settings.limits import check_memory

        fields = list(fields)
        if not fields:
            raise InputError("a bank needs at least one field")
        check_wall(wall)
        first = fields[0]
        scale = max(float(first.extent.max()), 1.0)
        for i, f in enumerate(fields[1:], start=1):
            same = (np.allclose(f.lower, first.lower, atol=1e-6 * scale)
                    and np.allclose(f.upper, first.upper, atol=1e-6 * scale))
            if not same:
                raise InputError(f"fields of different boxes in one bank: field {i}'s box "
                                  f"{f.bounds()} differs from field 0's {first.bounds()}")
            if f.active_axes != first.active_axes:
                raise InputError(f"field {i} extends along other axes than field 0")
        check_memory(bank_bytes(fields), f"a bank of {len(fields)} fields")
        step = float(np.median([f.spacing for f in fields])) if step_size is None else step_size
        detect = 2.0 * step if detection_range is None else detection_range
        # one environment per field: its checks, its starts and its lookup, then concatenated
        self.envs = [PlumeEnv(f, num_agents, step_size=step, detection_range=detect,
                              max_steps=max_steps, wall=wall) for f in fields]
        e0 = self.envs[0]
        self.fields, self.wall, self.num_agents = fields, wall, e0.num_agents
        self.axes, self.num_actions, self.action_names = e0.axes, e0.num_actions, e0.action_names
        self.step_size, self.detection_range, self.max_steps = step, detect, e0.max_steps
        self.point_offset = np.cumsum([0] + [f.n for f in fields[:-1]]).astype(np.int64)

    @property
    def num_fields(self) -> int:
        return len(self.fields)

    def default_params(self) -> BankParams:
        f32 = lambda x: jnp.asarray(np.asarray(x), jnp.float32)
        i32 = lambda x: jnp.asarray(np.asarray(x), jnp.int32)
        singles = [e.default_params() for e in self.envs]
        lower = self.fields[0].lower
        pairs = list(zip(self.envs, self.point_offset, strict=True))
        tables = [np.asarray(e.lookup.table, np.int64) + o for e, o in pairs]
        starts = [np.asarray(e.start_indices, np.int64) + o for e, o in pairs]
        p0 = singles[0]
        return BankParams(
            points=f32(np.concatenate([f.points - lower for f in self.fields])),
            conc=f32(np.concatenate([f.conc for f in self.fields])),
            table=i32(np.concatenate(tables)),
            table_offset=i32(np.cumsum([0] + [len(t) for t in tables[:-1]])),
            lut_shape=i32([e.lookup.shape for e in self.envs]),
            cell=f32([e.lookup.cell for e in self.envs]),
            upper=f32(self.fields[0].extent),
            moves=p0.moves,
            step_size=p0.step_size,
            detection_range=p0.detection_range,
            target=f32([e.target - lower for e in self.envs]),
            starts=i32(np.concatenate(starts)),
            start_offset=i32(np.cumsum([0] + [len(s) for s in starts[:-1]])),
            start_count=i32([len(s) for s in starts]),
            max_steps=p0.max_steps,
            reward_up=p0.reward_up,
            reward_down=p0.reward_down,
            reward_out=p0.reward_out,
            reward_found=p0.reward_found,
        )

    def _reset_agents(self, key, params):
        k_field, k_start = jax.random.split(key)
        f = jax.random.randint(k_field, (), 0, params.start_count.shape[0])
        s = jax.random.randint(k_start, (self.num_agents,), 0, params.start_count[f])
        point = params.starts[params.start_offset[f] + s]
        return BankAgents(point, jnp.full(self.num_agents, f, jnp.int32))

    def _move(self, key, agents: BankAgents, actions, params):
        idx, f = agents.point, agents.field

        def snap_in_field(p, rel):  # the lookup table of each agent's field
            shape = p.lut_shape[f]  # [n, 3]
            ijk = jnp.clip(jnp.floor(rel / p.cell[f]).astype(jnp.int32), 0, shape - 1)
            flat = (ijk[..., 0] * shape[..., 1] + ijk[..., 1]) * shape[..., 2] + ijk[..., 2]
            return p.table[p.table_offset[f] + flat]

        new_idx, out = land(params, idx, actions, self.wall == "stay", snap_to=snap_in_field)
        gap = params.points[new_idx] - params.target[f]
        found = (gap * gap).sum(-1) <= params.detection_range**2
        rose = params.conc[new_idx] > params.conc[idx]
        rewards = move_rewards(params, found, out, rose)
        return BankAgents(new_idx, f), rewards, found, jnp.zeros_like(found)

    def _obs(self, agents: BankAgents, params):
        idx = agents.point
        return jnp.concatenate([params.points[idx], params.conc[idx][:, None]], axis=-1)

    def obs_scale(self) -> np.ndarray:
        ext = np.where(self.fields[0].extent > 0, self.fields[0].extent, 1.0)
        top = max(f.max_concentration for f in self.fields)
        return np.append(ext, top).astype(np.float32)

    def positions(self, state, params):
        return params.points[state.agent.point]

    def describe(self) -> dict:
        return {**super().describe(), "fields": [f.digest for f in self.fields]}
