"""PettingZoo's parallel API over any registered environment.

    from mbmarl.adapters.pettingzoo import parallel_env
    env = parallel_env("plume", agents=4, field="leak.csv")     # or "grid", "two-region"
    obs, infos = env.reset(seed=0)
    obs, rewards, terminations, truncations, infos = env.step({a: 0 for a in env.agents})

Agents are ``agent_0 .. agent_{n-1}``; an agent that found the source (or, on the grid, left
it) is terminated, every agent is truncated at ``max_steps``, and a finished agent leaves
``env.agents`` (the JAX step keeps it frozen). Observations are the environment's own
(``(x, y, z, c)`` on a plume field, ``(x, y, v)`` on the grid) as ``Box(0, obs_scale)``; actions
``Discrete(num_actions)``. ``render()`` is not provided (``render_mode`` must be ``None``): use
``mbmarl field plot`` or :func:`mbmarl.plots.plot_trajectories` on recorded positions.
"""

from __future__ import annotations

import numpy as np
from pettingzoo import ParallelEnv

from mbmarl.adapters.common import Stepper, make
from mbmarl.errors import MbmarlError


class MbmarlParallelEnv(ParallelEnv):
    metadata = {"name": "mbmarl_env", "render_modes": []}

    def __init__(self, name: str = "plume", render_mode=None, **options):
        if render_mode is not None:
            raise MbmarlError("mbmarl environments do not render (render_mode must be None)")
        options.setdefault("agents", 1 if name.startswith("two-region") else 4)
        self.render_mode = None
        self._s = Stepper(make(name, **options))
        self.metadata = {"name": f"mbmarl_{self._s.env.name}", "render_modes": []}
        self.possible_agents = [f"agent_{i}" for i in range(self._s.env.num_agents)]
        self.agents = []

    def observation_space(self, agent):
        return self._s.observation_space

    def action_space(self, agent):
        return self._s.action_space

    def reset(self, seed=None, options=None):
        obs = self._s.reset(seed)
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            return {}, {}, {}, {}, {}
        a = np.zeros(len(self.possible_agents), np.int32)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions and agent in self.agents:
                a[i] = int(actions[agent])
        obs, rewards, term, trunc, _ = self._s.step(a)
        live = [(i, ag) for i, ag in enumerate(self.possible_agents) if ag in self.agents]
        out = (
            {ag: obs[i] for i, ag in live},
            {ag: float(rewards[i]) for i, ag in live},
            {ag: bool(term[i]) for i, ag in live},
            {ag: bool(trunc[i]) for i, ag in live},
            {ag: {} for _, ag in live},
        )
        self.agents = [ag for i, ag in live if not (term[i] or trunc[i])]
        return out

    def render(self):
        return None

    def close(self):
        pass


def parallel_env(name: str = "plume", **options) -> MbmarlParallelEnv:
    """PettingZoo's factory convention: ``parallel_env(name, agents=..., max_steps=...,
    field=..., step_size=..., detection_range=..., scenario=...)``."""
    return MbmarlParallelEnv(name, **options)
