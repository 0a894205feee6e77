"""A replay buffer as pure functions over a pytree (flashbax style): init, add, sample."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Buffer(NamedTuple):
    data: Any  # pytree of [capacity, ...] arrays
    pos: jax.Array  # next write index
    size: jax.Array  # number of valid entries


def init(example, capacity: int) -> Buffer:
    """``example``: one item (pytree of arrays without the leading axis)."""
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def add(buf: Buffer, items, mask=None) -> Buffer:
    """Add a batch (leading axis m) of items; rows with ``mask`` False are skipped."""
    capacity = jax.tree_util.tree_leaves(buf.data)[0].shape[0]
    m = jax.tree_util.tree_leaves(items)[0].shape[0]
    mask = jnp.ones(m, bool) if mask is None else mask
    offset = jnp.cumsum(mask) - 1
    idx = jnp.where(mask, (buf.pos + offset) % capacity, capacity)  # capacity: dropped
    data = jax.tree_util.tree_map(lambda d, x: d.at[idx].set(x, mode="drop"), buf.data, items)
    n = mask.sum().astype(jnp.int32)
    return Buffer(data, (buf.pos + n) % capacity, jnp.minimum(buf.size + n, capacity))


def sample(buf: Buffer, key, batch_size: int):
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buf.data)


def add_one(buf: Buffer, item, mask=True) -> Buffer:
    """Add one item (no leading axis) if ``mask``: an in-place slice update, cheaper than
    :func:`add`'s scatter inside a compiled loop."""
    capacity = jax.tree_util.tree_leaves(buf.data)[0].shape[0]

    def put(d, x):
        old = jax.lax.dynamic_index_in_dim(d, buf.pos, keepdims=False)
        row = jnp.where(mask, jnp.asarray(x, d.dtype), old)
        return jax.lax.dynamic_update_index_in_dim(d, row, buf.pos, 0)

    data = jax.tree_util.tree_map(put, buf.data, item)
    step = jnp.asarray(mask, jnp.int32)
    return Buffer(data, (buf.pos + step) % capacity, jnp.minimum(buf.size + step, capacity))


# ---- one buffer per agent, stacked on a leading agent axis ---------------------------------


def init_per_agent(example, capacity: int, n: int) -> Buffer:
    """``n`` empty buffers stacked on a leading agent axis."""
    one = init(example, capacity)
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), one)


def add_per_agent(buf: Buffer, items, mask) -> Buffer:
    """Agent i's item (leading agent axis) goes into agent i's buffer where ``mask[i]``."""
    return jax.vmap(add_one)(buf, items, mask)


def sample_per_agent(buf: Buffer, key, batch_size: int):
    """One minibatch from each agent's own buffer: leaves ``[n, batch_size, ...]``."""
    n = buf.pos.shape[0]
    return jax.vmap(lambda b, k: sample(b, k, batch_size))(buf, jax.random.split(key, n))


def mean_over_ready(buf: Buffer, batch_size: int, values: dict) -> dict:
    """Each ``[n]`` per-agent value averaged over the agents whose buffer holds a minibatch
    (NaN when none does): what a learner reports of a minibatch it drew from every buffer."""
    ready = buf.size >= batch_size
    return {k: jnp.where(ready, v, 0.0).sum() / ready.sum() for k, v in values.items()}
