"""Communication failure (Sect. II-C): every message is lost with probability p.

Every step each agent sends its state to every other agent; each directed message i -> j is
lost independently with probability ``p``. On loss the receiver keeps the last state it received
from that sender. An agent always knows its own current state. At deployment (reset) every agent
knows every agent's start state (they are launched together), so p = 1 means the others' states
stay frozen at their starts: no information after launch. p = 0 is perfect communication.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# the link's settings, where the command line reads them without JAX (re-exported here)
from mbmarl.core.comm_config import MESSAGE_LOSS, CommConfig, check_loss  # noqa: F401


class CommState(NamedTuple):
    last: jax.Array  # [receiver, sender, obs_dim] last received states
    received: jax.Array  # [receiver, sender] bool, whether the last step's message arrived


def comm_init(obs) -> CommState:
    n = obs.shape[0]
    return CommState(jnp.broadcast_to(obs[None], (n, *obs.shape)), jnp.ones((n, n), bool))


def arrivals(key, n: int, p):
    """``[receiver, sender]`` bool: which of one step's messages arrive (each lost with
    probability ``p``); an agent's own state always does."""
    return (jax.random.uniform(key, (n, n)) >= p) | jnp.eye(n, dtype=bool)


def comm_step(key, cs: CommState, obs, p) -> CommState:
    arrived = arrivals(key, obs.shape[0], p)
    last = jnp.where(arrived[..., None], obs[None], cs.last)
    return CommState(last, arrived)


def isolated(cs: CommState):
    """``[n]`` True where an agent received no message from any other agent this step."""
    n = cs.received.shape[0]
    others = cs.received & ~jnp.eye(n, dtype=bool)
    return ~others.any(axis=1) if n > 1 else jnp.zeros(n, bool)


def selector_inputs(cs: CommState):
    """``[n, n * obs_dim]``: each agent's own state first, then the others' as last received."""
    n = cs.last.shape[0]
    order = (jnp.arange(n)[:, None] + jnp.arange(n)[None, :]) % n  # row i: i, i+1, ...
    view = jnp.take_along_axis(cs.last, order[..., None], axis=1)
    return view.reshape(n, -1)
