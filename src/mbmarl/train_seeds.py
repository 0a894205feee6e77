"""Train K seeds at once: ``vmap`` over a leading seed axis of any ``(init, run_chunk)`` pair.

Seed s uses ``PRNGKey(s)`` split into its init key and its episode keys, exactly as a single
run of that seed would, so a vmapped run and K separate runs give the same numbers.
"""

from __future__ import annotations

import jax
import numpy as np


def seed_keys(seeds, episodes: int):
    inits, eps = [], []
    for s in seeds:
        k_init, k_run = jax.random.split(jax.random.PRNGKey(int(s)))
        inits.append(k_init)
        eps.append(jax.random.split(k_run, episodes))
    return jax.numpy.stack(inits), jax.numpy.stack(eps)


def train_seeds(init, run_chunk, seeds, episodes: int, chunk: int = 10, extra=None, progress=None):
    """Returns (carries stacked over seeds, metrics as numpy ``[K, episodes, ...]``).

    ``extra``: a pytree with a leading seed axis passed to ``run_chunk`` as its third argument
    (e.g. each seed's behavior set). ``progress(done, total)`` between chunks."""
    k_init, k_eps = seed_keys(seeds, episodes)
    carries = jax.vmap(init)(k_init)
    if extra is None:
        step = jax.jit(jax.vmap(run_chunk))
    else:
        step = jax.jit(jax.vmap(run_chunk, in_axes=(0, 0, 0)))
    parts = []
    for start in range(0, episodes, chunk):
        keys = k_eps[:, start : start + chunk]
        if extra is None:
            carries, m = step(carries, keys)
        else:
            carries, m = step(carries, keys, extra)
        parts.append(jax.device_get(m))
        if progress:
            progress(start + keys.shape[1], episodes)
    metrics = {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=1) for k in parts[0]}
    return carries, metrics


def unstack(tree, i: int):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *trees)
