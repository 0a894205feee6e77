"""PettingZoo's parallel API over any registered environment.

    from mbmarl.adapters.pettingzoo import parallel_env
    env = parallel_env("plume", agents=4, field="leak.csv")     # or "grid", "two-region"
    obs, infos = env.reset(seed=0)
    obs, rewards, terminations, truncations, infos = env.step({a: 0 for a in env.agents})

Agents are ``agent_0 .. agent_{n-1}``; an agent that found the source (or, on the grid, left
it) is terminated, every agent is truncated at ``max_steps``, and a finished agent leaves
``env.agents`` (the JAX step keeps it frozen). Observations are the environment's own
(``(x, y, z, c)`` on a plume field, ``(x, y, v)`` on the grid) as ``Box(0, obs_scale)``; actions
``Discrete(num_actions)``; every live agent needs an action in range (an unknown agent, a missing
one or an action out of range is refused with
:class:`~mbmarl.support.errors.InputError`; a finished
agent's action is ignored), and ``infos[agent]["is_success"]`` says whether it found the
source. With SuperSuit's vector wrappers, add ``supersuit.black_death_v3`` first (it keeps
finished agents in the arrays). ``render_mode="rgb_array"``: ``render()`` returns the frame
of the current step (the field from above at the agents' depth, every agent and its trail;
:mod:`mbmarl.reporting.frames`).
"""

from __future__ import annotations

import numpy as np
from pettingzoo import ParallelEnv

from mbmarl.adapters.common import RENDER_FPS, Stepper, agent_infos, check_action, check_seed, make
from mbmarl.support.errors import InputError


class MbmarlParallelEnv(ParallelEnv):
    metadata = {"name": "mbmarl_env", "render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, name: str = "plume", render_mode=None, **options):
        options.setdefault("agents", 1 if name.startswith("two-region") else 4)
        self._s = Stepper(make(name, **options), render_mode)
        self.render_mode = self._s.render_mode
        self.metadata = {**self.metadata, "name": f"mbmarl_{self._s.env.name}"}
        self.possible_agents = [f"agent_{i}" for i in range(self._s.env.num_agents)]
        self.agents = []

    @property
    def state_space(self):
        """Every agent's observation, concatenated (finished agents as they ended)."""
        from gymnasium import spaces

        one = self._s.observation_space
        n = len(self.possible_agents)
        return spaces.Box(np.tile(one.low, n), np.tile(one.high, n), dtype=np.float32)

    def state(self):
        """The global state a centralized critic reads: :attr:`state_space`'s array."""
        if self._s.state is None:
            raise InputError("state() before reset(): reset the environment first")
        return self._obs.reshape(-1).copy()

    def observation_space(self, agent):
        return self._s.observation_space

    def action_space(self, agent):
        return self._s.action_space

    def reset(self, seed=None, options=None):
        obs = self._obs = self._s.reset(check_seed(seed))
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict):
        if self._s.state is None:
            raise InputError("step() before reset(): reset the environment first")
        if not self.agents:
            return {}, {}, {}, {}, {}
        unknown = [k for k in actions if k not in self.possible_agents]
        if unknown:
            raise InputError(f"unknown agent(s) {unknown[:3]} (the agents are "
                              f"{self.possible_agents[0]}..{self.possible_agents[-1]})")
        missing = [ag for ag in self.agents if ag not in actions]
        if missing:  # the JAX step needs an action for every live agent: none is guessed
            raise InputError(f"no action for live agent(s) {missing[:3]}")
        a = np.zeros(len(self.possible_agents), np.int32)
        for i, agent in enumerate(self.possible_agents):
            if agent in self.agents:  # a finished agent's action is ignored: it is frozen
                a[i] = check_action(actions[agent], self._s.env.num_actions,
                                    f"action of {agent}")
        obs, rewards, term, trunc, info = self._s.step(a)
        self._obs = obs
        per = agent_infos(info)
        live = [(i, ag) for i, ag in enumerate(self.possible_agents) if ag in self.agents]
        out = (
            {ag: obs[i] for i, ag in live},
            {ag: float(rewards[i]) for i, ag in live},
            {ag: bool(term[i]) for i, ag in live},
            {ag: bool(trunc[i]) for i, ag in live},
            {ag: per[i] for i, ag in live},
        )
        self.agents = [ag for i, ag in live if not (term[i] or trunc[i])]
        return out

    def render(self):
        """The current frame (:mod:`mbmarl.reporting.frames`) with ``render_mode="rgb_array"``,
        else ``None``."""
        return self._s.render()

    def close(self):
        pass


def parallel_env(name: str = "plume", **options) -> MbmarlParallelEnv:
    """PettingZoo's factory convention: ``parallel_env(name, agents=..., max_steps=...,
    field=..., step_size=..., detection_range=..., scenario=...)``."""
    return MbmarlParallelEnv(name, **options)
