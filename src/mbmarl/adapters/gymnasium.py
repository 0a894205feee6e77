"""Single-agent Gymnasium environments over the JAX step. Importing this module registers

    mbmarl/Plume-v0       the plume search (``field=PATH``, ``step_size=``, ``detection_range=``)
    mbmarl/Grid-v0        the 30 x 30 grid
    mbmarl/TwoRegion-v0   the field experiment (``scenario="blue"`` or ``"green"``)

with ``max_steps=`` for all, e.g. ``gymnasium.make("mbmarl/Plume-v0", field="leak.csv")``.
One agent: the episode ends (terminated) when it finds the source or, on the grid, leaves it;
it is truncated at ``max_steps`` (the environment's own limit, so no ``TimeLimit`` wrapper is
added). ``render()`` is not provided. For several agents use :mod:`mbmarl.adapters.pettingzoo`.
"""

from __future__ import annotations

import gymnasium as gym

from mbmarl.adapters.common import Stepper, make


class MbmarlEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, name: str = "plume", render_mode=None, **options):
        self._s = Stepper(make(name, agents=1, **options))
        self.observation_space = self._s.observation_space
        self.action_space = self._s.action_space
        self.render_mode = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._s.reset(seed)[0], {}

    def step(self, action):
        obs, rewards, term, trunc, _ = self._s.step([int(action)])
        return obs[0], float(rewards[0]), bool(term[0]), bool(trunc[0]), {}


IDS = {"mbmarl/Plume-v0": "plume", "mbmarl/Grid-v0": "grid", "mbmarl/TwoRegion-v0": "two-region"}

for _id, _name in IDS.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point=MbmarlEnv, kwargs={"name": _name}, disable_env_checker=True)
