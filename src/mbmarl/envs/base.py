"""The shared multi-agent environment interface (gymnax / JaxMARL style, stacked agent axis).

``reset(key, params) -> (obs, state)`` and
``step(key, state, actions, params) -> (obs, state, rewards, dones, info)`` are pure functions;
every per-agent array has a leading axis of size ``num_agents``. Params are a pytree, so one
compiled step serves many configurations and fields of the same size.

Episode rules shared by all environments (implemented once, here):
- an agent that is done stays where it is and gets reward 0 for the rest of the episode;
- every agent is done at ``params.max_steps`` (``info["truncated"]``);
- ``info["episode_done"]`` is true once all agents are done. ``step`` does not auto-reset:
  training loops reset when they see it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class EnvState(NamedTuple):
    agent: Any  # environment-specific per-agent pytree, leading axis num_agents
    done: jax.Array  # [n] bool
    success: jax.Array  # [n] bool, reached the target
    steps: jax.Array  # [n] int32, steps taken while not done
    t: jax.Array  # [] int32


class MultiAgentEnv:
    """Subclasses set ``num_agents``, ``num_actions``, ``obs_dim`` and implement the hooks."""

    name: str = "env"
    num_agents: int
    num_actions: int
    obs_dim: int

    def default_params(self):
        raise NotImplementedError

    def obs_scale(self):
        """``[obs_dim]`` numbers a network divides observations by (roughly unit inputs)."""
        raise NotImplementedError

    def describe(self) -> dict:
        """JSON-able description for provenance (datasets, behavior sets, run folders)."""
        return {
            "name": self.name,
            "num_agents": self.num_agents,
            "num_actions": self.num_actions,
            "obs_dim": self.obs_dim,
        }

    def _reset_agents(self, key, params):
        raise NotImplementedError

    def _move(self, key, agent, actions, params):
        """Return (agent, rewards [n], reached [n] bool, failed [n] bool)."""
        raise NotImplementedError

    def _obs(self, agent, params):
        raise NotImplementedError

    def reset(self, key, params):
        agent = self._reset_agents(key, params)
        n = self.num_agents
        state = EnvState(
            agent=agent,
            done=jnp.zeros(n, bool),
            success=jnp.zeros(n, bool),
            steps=jnp.zeros(n, jnp.int32),
            t=jnp.zeros((), jnp.int32),
        )
        return self._obs(agent, params), state

    def step(self, key, state: EnvState, actions, params):
        actions = jnp.asarray(actions, jnp.int32)
        moved, rewards, reached, failed = self._move(key, state.agent, actions, params)
        active = ~state.done

        def keep_done(new, old):
            mask = active.reshape(active.shape + (1,) * (new.ndim - 1))
            return jnp.where(mask, new, old)

        agent = jax.tree_util.tree_map(keep_done, moved, state.agent)
        reached = active & reached
        t = state.t + 1
        truncated = t >= params.max_steps
        done = state.done | reached | (active & failed) | truncated
        new_state = EnvState(
            agent=agent,
            done=done,
            success=state.success | reached,
            steps=state.steps + active.astype(jnp.int32),
            t=t,
        )
        info = {
            "reached": reached,
            "success": new_state.success,
            "failed": active & failed & ~reached,
            "truncated": truncated,
            "episode_done": jnp.all(done),
            "steps": new_state.steps,
        }
        rewards = jnp.where(active, rewards, 0.0).astype(jnp.float32)
        return self._obs(agent, params), new_state, rewards, done, info
