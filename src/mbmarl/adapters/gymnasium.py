"""Single-agent Gymnasium environments over the JAX step. Importing this module registers

    mbmarl/Plume-v0       the plume search (``field=PATH``, ``step_size=``, ``detection_range=``)
    mbmarl/Grid-v0        the 30 x 30 grid
    mbmarl/TwoRegion-v0   the field experiment (``scenario="blue"`` or ``"green"``)

with ``max_steps=`` for all, e.g. ``gymnasium.make("mbmarl/Plume-v0", field="leak.csv")``.
One agent: the episode ends (terminated) when it finds the source or, on the grid, leaves it;
it is truncated at ``max_steps`` (the environment's own limit, so no ``TimeLimit`` wrapper is
added). The ids are **single-agent** (``agents`` is not an option here): for several agents use
:mod:`mbmarl.adapters.pettingzoo`; for many copies at once, :class:`MbmarlVectorEnv` (one
``vmap`` of the JAX step, also reached by ``gymnasium.make_vec(id, num_envs,
vectorization_mode="vector_entry_point")``). ``info["is_success"]`` says whether the agent found
the source (Stable-Baselines3 reads it). An action outside ``Discrete(n)`` is refused with
:class:`~mbmarl.support.errors.InputError`. ``render_mode="rgb_array"`` gives ``render()``
frames (:mod:`mbmarl.reporting.frames`: the field from above, the agents and their trails), so
``gymnasium.wrappers.RecordVideo`` records episodes; the vector environment's ``render()``
gives one frame per copy.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np

from mbmarl.adapters.common import (
    RENDER_FPS,
    SEED_LIMIT,
    Stepper,
    agent_infos,
    check_action,
    check_copies,
    check_render_mode,
    check_seed,
    ends,
    field_index,
    make,
    positions,
    seed_keys,
)
from mbmarl.adapters.ids import IDS, register  # noqa: F401 (IDS: the ids, here too)
from mbmarl.support.errors import InputError

_IMPORTED_BY = os.getpid()
FORKED = ("an mbmarl environment cannot run in a forked process (JAX would hang): use "
          "vectorization_mode='vector_entry_point' (one vmap, fastest), or "
          "vector_kwargs={'context': 'spawn'} for 'async'")


def _not_forked() -> None:
    """JAX in a process forked from one that runs it deadlocks, and gymnasium's AsyncVectorEnv
    forks by default on Linux: one line with the ways that work, instead of a hang. Refused in
    the parent, where AsyncVectorEnv makes its first copy to read the spaces, and again in a
    forked child."""
    import multiprocessing as mp
    import sys

    def forks(context) -> bool:
        return (context or mp.get_start_method(allow_none=True) or "fork") == "fork"

    if os.getpid() != _IMPORTED_BY:  # a fork of the process that imported this module
        raise InputError(FORKED)
    frame = sys._getframe(1)
    while frame is not None:
        owner = frame.f_locals.get("self")
        if isinstance(owner, gym.vector.AsyncVectorEnv) and forks(owner.context):
            raise InputError(FORKED)
        frame = frame.f_back


def _single_agent(options):
    _not_forked()
    if "agents" in options:
        raise InputError("the mbmarl Gymnasium ids are single-agent; for several agents use "
                          "mbmarl.adapters.pettingzoo.parallel_env(name, agents=N)")


class MbmarlEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, name: str = "plume", render_mode=None, **options):
        _single_agent(options)
        self._s = Stepper(make(name, agents=1, **options), render_mode)
        self.observation_space = self._s.observation_space
        self.action_space = self._s.action_space
        self.render_mode = self._s.render_mode

    def render(self):
        return self._s.render()

    # the registry's spec, with the step limit this environment was made with (the
    # environment truncates itself: gymnasium adds no TimeLimit, as the id has none)
    @property
    def spec(self):
        return self._spec

    @spec.setter
    def spec(self, value):
        import dataclasses

        self._spec = (None if value is None else
                      dataclasses.replace(value, max_episode_steps=self._s.env.max_steps))

    def reset(self, *, seed=None, options=None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        return self._s.reset(seed)[0], {}

    def step(self, action):
        a = check_action(action, self._s.env.num_actions)
        obs, rewards, term, trunc, info = self._s.step([a])
        return obs[0], float(rewards[0]), bool(term[0]), bool(trunc[0]), agent_infos(info)[0]


class MbmarlVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` single-agent copies stepped together by one ``vmap`` of the JAX step.

    Autoreset is ``SAME_STEP``: when a copy's episode ends, ``step`` returns the first
    observation of its next episode, with the last one in ``infos["final_obs"]`` (masked by
    ``infos["_final_obs"]``). ``reset(seed=s)`` gives copy i the key stream ``PRNGKey(s + i)``,
    so copy i's first episode is :class:`MbmarlEnv`'s with ``seed=s + i`` (tested)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS,
                "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 8, name: str = "plume", render_mode=None, **options):
        import jax

        from mbmarl.core import loop

        _single_agent(options)
        self.render_mode = check_render_mode(render_mode)
        env = make(name, agents=1, **options)
        num_envs = check_copies(env, num_envs)
        self._frames = None
        self._env, self._params, self._loop = env, env.default_params(), loop
        self.num_envs = int(num_envs)
        one = Stepper(env)
        self.single_observation_space = one.observation_space
        self.single_action_space = one.action_space
        self.observation_space = gym.vector.utils.batch_space(one.observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(one.action_space, num_envs)
        self._split = jax.jit(jax.vmap(jax.random.split))
        self._reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
        self._step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
        self._keys = jax.vmap(jax.random.PRNGKey)(np.arange(num_envs))
        self._state = None

    def _next_keys(self):
        both = self._split(self._keys)
        self._keys = both[:, 0]
        return both[:, 1]

    def reset(self, *, seed=None, options=None):

        seed = check_seed(seed)
        if seed is not None:
            if seed + self.num_envs > SEED_LIMIT:  # copy i's seed is seed + i
                raise InputError(f"seed + num_envs must be at most 2**64, got {seed} + "
                                  f"{self.num_envs}")
            self._keys = seed_keys(seed, self.num_envs)
        obs, self._state = self._reset(self._next_keys(), self._params)
        if self.render_mode:
            self._start_frames(obs, self._state, range(self.num_envs))
        return np.array(obs[:, 0]), {}

    def _start_frames(self, obs, state, copies) -> None:
        """Copy i's frames from its first observation ([copies, 1, obs_dim])."""
        from mbmarl.reporting.frames import Frames

        if self._frames is None:
            first = Frames(self._env)
            self._frames = [first] + [first.sibling() for _ in range(self.num_envs - 1)]
        for i in copies:
            self._frames[i].start(positions(obs[i]),
                                  field_index(state, i))

    def render(self):
        """One frame per copy (``None`` without a render mode)."""
        if not self.render_mode:
            return None
        if self._state is None:
            raise InputError("render() before reset(): reset the environment first")
        success, done = np.asarray(self._state.success), np.asarray(self._state.done)
        return tuple(f.image(success[i], ~done[i]) for i, f in enumerate(self._frames))

    def step(self, actions):
        import jax

        if self._state is None:
            raise InputError("step() before reset(): reset the environment first")
        acts = np.asarray(actions)
        if acts.shape != (self.num_envs,) or acts.dtype.kind not in "iu" or (
            acts.size and (acts.min() < 0 or acts.max() >= self._env.num_actions)
        ):
            raise InputError(f"actions must be {self.num_envs} integers in 0.."
                              f"{self._env.num_actions - 1}, got shape {acts.shape} dtype "
                              f"{acts.dtype}")
        acts = acts.astype(np.int32).reshape(self.num_envs, 1)
        obs, state, rewards, _, info = self._step(
            self._next_keys(), self._state, acts, self._params
        )
        info = jax.device_get(info)
        term, trunc = (x[:, 0] for x in ends(info))
        done = term | trunc
        final = np.array(obs[:, 0])
        if done.any():
            new_obs, new_state = self._reset(self._next_keys(), self._params)
            state = self._loop.masked(done, new_state, state)
            obs = self._loop.masked(done, new_obs, obs)
        self._state = state
        if self.render_mode:
            for i, f in enumerate(self._frames):
                f.move(positions(final[i][None]))
            self._start_frames(np.asarray(obs), state, np.flatnonzero(done))
        success = np.asarray(info["reached"])[:, 0]
        infos = {"is_success": success, "_is_success": np.ones(self.num_envs, bool)}
        if done.any():
            infos |= {"final_obs": final, "_final_obs": done}
        return np.array(obs[:, 0]), np.asarray(rewards[:, 0]), term, trunc, infos


register()  # the ids (also registered by ``import mbmarl`` once gymnasium is imported)
