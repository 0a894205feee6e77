"""Environment 2: the paper's modified MiniGrid-Empty, 30 x 30, several agents.

Layout as minigrid's ``EmptyEnv(size=30)``: walls on the border, free cells 1..28 in x and y,
goal at (size-2, size-2) (bottom right). Choices the paper leaves open:
- four moves: right (+x), left (-x), down (+y), up (-y) (minigrid's y grows downwards); no
  turning, unlike minigrid's own actions;
- start cells uniform in the upper-left part: free cells with x, y <= ``start_max``
  (default: the upper-left quadrant, 1..14);
- d is the Manhattan distance to the goal; every move gives 1 / (d + 1) at the new cell;
- moving into the border wall ("off the grid") gives -10 and ends that agent's episode;
  reaching the goal gives 1 / (0 + 1) = 1 and ends it; agents do not block each other;
- observation (x, y, v) with v = 1 / (d + 1), the location-related reading.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.envs.base import MultiAgentEnv
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError

MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int32)


class GridParams(NamedTuple):
    size: jax.Array
    goal: jax.Array  # [2]
    start_max: jax.Array
    max_steps: jax.Array
    reward_out: jax.Array


class GridEnv(MultiAgentEnv):
    name = "grid"
    num_actions = 4
    obs_dim = 3
    action_names = ["right", "left", "down", "up"]

    def __init__(
        self,
        num_agents: int = 4,
        size: int = 30,
        max_steps: int = MAX_STEPS,
        start_max: int | None = None,
    ):
        if num_agents < 1:
            raise InputError(f"num_agents must be >= 1, got {num_agents}")
        if size < 4:
            raise InputError(f"grid size must be >= 4, got {size}")
        self.num_agents = int(num_agents)
        self.size = int(size)
        self.max_steps = int(max_steps)
        self.start_max = int(start_max) if start_max is not None else (size - 2) // 2
        if not 1 <= self.start_max <= size - 3:  # size - 2 would allow starting on the goal
            raise InputError(f"start_max must be in 1..{size - 3}, got {self.start_max}")
        if self.max_steps < 1:
            raise InputError(f"max_steps must be >= 1, got {self.max_steps}")

    def default_params(self) -> GridParams:
        return GridParams(
            size=jnp.asarray(self.size, jnp.int32),
            goal=jnp.asarray([self.size - 2, self.size - 2], jnp.int32),
            start_max=jnp.asarray(self.start_max, jnp.int32),
            max_steps=jnp.asarray(self.max_steps, jnp.int32),
            reward_out=jnp.asarray(-10.0, jnp.float32),
        )

    def layout(self) -> np.ndarray:
        """Characters [x, y]: 'W' wall, 'G' goal, '.' free (compare with minigrid's grid)."""
        grid = np.full((self.size, self.size), ".", dtype="<U1")
        grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = "W"
        grid[self.size - 2, self.size - 2] = "G"
        return grid

    def obs_scale(self) -> np.ndarray:
        return np.array([self.size, self.size, 1.0], np.float32)

    def _reset_agents(self, key, params):
        pos = jax.random.randint(key, (self.num_agents, 2), 1, params.start_max + 1)
        return pos.astype(jnp.int32)

    def _move(self, key, pos, actions, params):
        new = pos + jnp.asarray(MOVES)[actions]
        out = jnp.any((new < 1) | (new > params.size - 2), axis=-1)
        new = jnp.where(out[:, None], pos, new)
        d = jnp.abs(new - params.goal).sum(-1)
        reached = (d == 0) & ~out
        rewards = jnp.where(out, params.reward_out, 1.0 / (d + 1.0))
        return new, rewards, reached, out

    def _obs(self, pos, params):
        d = jnp.abs(pos - params.goal).sum(-1)
        return jnp.concatenate(
            [pos.astype(jnp.float32), (1.0 / (d + 1.0))[:, None].astype(jnp.float32)], axis=-1
        )
