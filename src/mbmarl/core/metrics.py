"""Per-episode metrics shared by every algorithm, and confidence intervals over seeds.

Per episode: the average reward per agent per step (the paper's y-axis: total reward of all
agents / total agent-steps taken while not done), whether the source was found by any agent and
by each agent, the steps until the first agent found it (NaN when none did), the episode length
(steps until every agent was done, or the step limit) and each agent's steps (until it found the
source, else the steps it ran: what time to the source with failures counted needs).
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np
from scipy import stats

METRIC_KEYS = ("avg_reward", "success_any", "success", "steps_to_find", "episode_length",
               "agent_steps")


def episode_metrics(total_reward, state) -> dict:
    """From the per-agent reward sums ``[n]`` and the final :class:`EnvState` (traceable)."""
    agent_steps = jnp.maximum(state.steps.sum(), 1)
    first = jnp.where(state.success, state.steps, jnp.iinfo(jnp.int32).max).min()
    return {
        "avg_reward": total_reward.sum() / agent_steps,
        "success_any": state.success.any(),
        "success": state.success,
        "steps_to_find": jnp.where(state.success.any(), first, -1),
        "episode_length": state.steps.max(),
        "agent_steps": state.steps,
    }


def to_records(m: dict, seed: int | None = None, algo: str | None = None) -> list[dict]:
    """Episode-major JSON-able rows (``-1`` steps become ``None``)."""
    m = {k: np.asarray(v) for k, v in m.items()}
    rows = []
    for e in range(len(m["avg_reward"])):
        steps = int(m["steps_to_find"][e])
        row = {
            "episode": e,
            "avg_reward": float(m["avg_reward"][e]),
            "success_any": bool(m["success_any"][e]),
            "success": [bool(x) for x in m["success"][e]],
            "steps_to_find": steps if steps >= 0 else None,
            "episode_length": int(m["episode_length"][e]),
        }
        if seed is not None:
            row["seed"] = seed
        if algo is not None:
            row["algo"] = algo
        rows.append(row)
    return rows


def mean_ci(x, axis=0, level=0.95):
    """Mean and half-width of the Student-t confidence interval over ``axis`` (seeds)."""
    x = np.asarray(x, dtype=np.float64)
    n = np.sum(~np.isnan(x), axis=axis)  # NaN: a seed without a value (no success, say)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns give NaN, on purpose
        mean = np.nanmean(x, axis=axis)
        sem = np.nanstd(x, axis=axis, ddof=1) / np.sqrt(np.maximum(n, 1))
    half = np.where(n >= 2, sem * stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)), 0.0)
    return mean, half


def smooth(x, window: int):
    """Trailing moving average along the last axis (window clipped at the start)."""
    x = np.asarray(x, dtype=np.float64)
    if window <= 1:
        return x
    c = np.cumsum(np.pad(x, [(0, 0)] * (x.ndim - 1) + [(1, 0)]), axis=-1)
    idx = np.arange(1, x.shape[-1] + 1)
    lo = np.maximum(idx - window, 0)
    return (c[..., idx] - c[..., lo]) / (idx - lo)
