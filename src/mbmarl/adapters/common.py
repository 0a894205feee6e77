"""What both adapters share: an environment by name and keyword options, its spaces, and a
host-side stepper over the jitted JAX functions with its own key stream.

Keys: ``reset(seed=s)`` starts the stream ``PRNGKey(s)``; every reset and every step splits the
next key off it (``key, sub = split(key)``), so an episode is reproducible from its seed and the
JAX episode with the same keys and actions is identical (tested).
"""

from __future__ import annotations

import jax
import numpy as np
from gymnasium import spaces

from mbmarl.envs.registry import env_spec, make_env
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.settings.limits import check_memory
from mbmarl.support.errors import INT_LIMIT, InputError


def make(
    name: str = "plume",
    agents: int = 1,
    max_steps: int = MAX_STEPS,
    field=None,
    step_size=None,
    detection_range=None,
    scenario: str = "green",
):
    """``name``: a registered environment; ``"two-region"`` takes ``scenario`` (blue/green)."""
    if name == "two-region":
        if scenario not in ("blue", "green"):
            raise InputError(f"scenario must be 'blue' or 'green', got {scenario!r}")
        name = f"two-region-{scenario}"
    return make_env(env_spec(name, field, agents, max_steps, step_size, detection_range))


SEED_LIMIT = 2**64  # Gymnasium's seeds (SB3 draws them below 2**32)


def check_seed(seed):
    """``None`` or the seed as an int below 2**64: 1.7 would be truncated, -1 is no seed."""
    if seed is None:
        return None
    whole = isinstance(seed, int | np.integer) and not isinstance(seed, bool)
    if not whole or not 0 <= seed < SEED_LIMIT:
        raise InputError(f"seed must be None or an integer in 0..2**64-1, got {seed!r}")
    return int(seed)


def seed_keys(seed: int, n: int = 1):
    """``[n, 2]`` keys of the seeds ``seed + i``: ``PRNGKey(seed + i)`` below 2**31 (the
    command line's seeds), both 32-bit halves above (``PRNGKey`` would wrap 2**32 round to
    seed 0's stream)."""
    s = np.uint64(seed) + np.arange(n, dtype=np.uint64)
    return jax.numpy.asarray(np.stack([s >> np.uint64(32), s & np.uint64(0xFFFFFFFF)],
                                      1).astype(np.uint32))


def check_copies(env, copies: int) -> int:
    """``copies`` episodes of ``env`` at once fit in memory (their states sized without
    allocating them: the JAX step's shapes), or one :class:`InputError` line."""
    if isinstance(copies, bool) or not isinstance(copies, int | np.integer) or not (
            1 <= copies < INT_LIMIT):
        raise InputError(f"num_envs must be an integer in 1..2**31-1, got {copies!r}")
    key = jax.ShapeDtypeStruct((2,), np.uint32)
    shapes = jax.eval_shape(env.reset, key, env.default_params())
    one = sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree_util.tree_leaves(shapes))
    what = (f"{copies:,} copies of the environment" if copies > 1
            else f"the environment with {env.num_agents:,} agents")
    check_memory(4.0 * copies * (one + 16), what)  # 4: a step's temporaries beside the state
    return int(copies)


RENDER_FPS = 10


def check_render_mode(mode):
    """``None`` or ``"rgb_array"`` (frames of :mod:`mbmarl.reporting.frames`)."""
    if mode is None or mode == "rgb_array":
        return mode
    if mode == "human":
        raise InputError("render_mode 'human' is not offered (mbmarl opens no window): use "
                          "'rgb_array' and show or record the frames (gymnasium's RecordVideo)")
    raise InputError(f"unknown render_mode {mode!r} (None or 'rgb_array')")


def positions(obs):
    """The agents' positions in observations ``[n, obs_dim]``: every column but the reading."""
    return np.asarray(obs)[:, :-1]


def field_index(state, copy: int | None = None) -> int:
    """The episode's field in a bank of fields (0 in a single world); ``copy``: of a vector
    environment's states."""
    f = getattr(state.agent, "field", None)
    if f is None:
        return 0
    f = np.asarray(f)
    return int((f if copy is None else f[copy]).reshape(-1)[0])


class Stepper:
    """Jitted ``reset`` / ``step`` of one environment with a key stream on the host, and its
    frames when ``render_mode`` is ``"rgb_array"``."""

    def __init__(self, env, render_mode=None):
        check_copies(env, 1)
        self.render_mode = check_render_mode(render_mode)
        if self.render_mode:
            from mbmarl.reporting.frames import Frames

            self.frames = Frames(env)
        self.env = env
        self.params = env.default_params()
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self.key = jax.random.PRNGKey(np.random.SeedSequence().entropy % (2**31))
        self.state = None
        # every observation lies in [0, obs_scale]: positions from the lower corner, readings >= 0
        high = np.asarray(env.obs_scale(), np.float32)
        self.observation_space = spaces.Box(np.zeros_like(high), high, dtype=np.float32)
        self.action_space = spaces.Discrete(env.num_actions)

    def render(self):
        """The frame of the current step (``None`` without a render mode)."""
        if not self.render_mode:
            return None
        if self.state is None:
            raise InputError("render() before reset(): reset the environment first")
        return self.frames.image(np.asarray(self.state.success), ~np.asarray(self.state.done))

    def _next_key(self):
        self.key, sub = jax.random.split(self.key)
        return sub

    def reset(self, seed=None):
        seed = check_seed(seed)
        if seed is not None:
            self.key = seed_keys(seed)[0]
        obs, self.state = self._reset(self._next_key(), self.params)
        if self.render_mode:
            self.frames.start(positions(obs), field_index(self.state))
        return np.array(obs)  # a writable copy (a JAX array's view is read-only)

    def step(self, actions):
        if self.state is None:
            raise InputError("step() before reset(): reset the environment first")
        obs, self.state, rewards, _, info = self._step(
            self._next_key(), self.state, np.asarray(actions, np.int32), self.params
        )
        info = jax.device_get(info)
        terminated, truncated = ends(info)
        if self.render_mode:
            self.frames.move(positions(obs))
        return np.array(obs), np.asarray(rewards), terminated, truncated, info


def check_action(action, n: int, who: str = "action") -> int:
    """An action of ``Discrete(n)`` as an int, or one :class:`InputError` line: a JAX step
    would silently clip 99 or -1 to a legal move."""
    a = np.asarray(action)
    if a.size != 1 or a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and
                                                    not float(a.ravel()[0]).is_integer()):
        raise InputError(f"{who} must be one integer in 0..{n - 1}, got {action!r}")
    v = int(a.ravel()[0])
    if not 0 <= v < n:
        raise InputError(f"{who} must be in 0..{n - 1}, got {v}")
    return v


def agent_infos(info) -> list[dict]:
    """Per agent: ``is_success`` (found the source: what Stable-Baselines3 tracks) and
    ``found_source``, ``failed`` (left the grid), ``steps``."""
    reached = np.asarray(info["reached"]).reshape(-1)
    failed = np.asarray(info["failed"]).reshape(-1)
    return [{"is_success": bool(r), "found_source": bool(r), "failed": bool(f)}
            for r, f in zip(reached, failed, strict=True)]


def ends(info):
    """``(terminated, truncated)`` per agent from a step's info (host arrays): found the source
    or failed, else cut by the step limit."""
    terminated = np.asarray(info["reached"] | info["failed"])
    truncated = np.broadcast_to(np.asarray(info["truncated"])[..., None], terminated.shape)
    return terminated, truncated & ~terminated
