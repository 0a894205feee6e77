"""Stable-Baselines3 over the JAX-vectorised environment, with no glue of the user's own:

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor
    from mbmarl.adapters.sb3 import SB3VecEnv

    env = VecMonitor(SB3VecEnv(16, "grid"))  # 16 single-agent copies, one vmap of the JAX step
    PPO("MlpPolicy", env).learn(10_000)

:class:`SB3VecEnv` is an SB3 ``VecEnv`` over :class:`mbmarl.adapters.gymnasium.MbmarlVectorEnv`
(same names and options: ``"plume"`` with ``field=``, ``"grid"``, ``"two-region"``;
``max_steps=``). SB3's conventions: ``done`` is terminated or truncated; a finished copy's last
observation is ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
says whether the step limit cut it (so SB3 bootstraps from it); ``infos[i]["is_success"]``
(found the source) feeds SB3's success rate. ``seed(s)`` before ``reset()`` gives copy i the
episodes of ``MbmarlEnv`` reset with ``seed=s + i``. Needs the ``sb3`` extra
(``pip install "mbmarl[sb3]"``: stable-baselines3 and a CPU torch).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from mbmarl.adapters.gymnasium import MbmarlVectorEnv
from mbmarl.support.errors import InputError


class SB3VecEnv(VecEnv):
    def __init__(self, num_envs: int = 8, name: str = "plume", render_mode=None, **options):
        self.venv = MbmarlVectorEnv(num_envs, name, render_mode=render_mode, **options)
        self._actions = None
        super().__init__(self.venv.num_envs, self.venv.single_observation_space,
                         self.venv.single_action_space)

    def reset(self):
        seed = self._seeds[0] if self._seeds else None  # seed(s) gave copy i the seed s + i
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        if self._actions is None:
            raise InputError("step_wait() without step_async(actions) first")
        obs, rewards, term, trunc, infos = self.venv.step(self._actions)
        self._actions = None
        done = term | trunc
        out = []
        for i in range(self.num_envs):
            info = {"is_success": bool(infos["is_success"][i])}
            if done[i]:
                info["terminal_observation"] = infos["final_obs"][i]
                info["TimeLimit.truncated"] = bool(trunc[i])
            out.append(info)
        return obs, rewards.astype(np.float32), done, out

    def close(self) -> None:
        self.venv.close()

    def get_images(self):
        """One frame per copy with ``render_mode="rgb_array"`` (SB3's ``render()`` tiles them)."""
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    # the copies are one vmapped environment: an attribute is the same for every index
    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        if len(self._get_indices(indices)) != self.num_envs:
            raise InputError("the copies are one vmapped environment: set_attr applies to all")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise InputError(f"env_method({method_name!r}): the copies are one vmapped environment "
                          "with no per-copy methods")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))
