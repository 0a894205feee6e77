"""Resource estimates checked before any work: a size that cannot fit is refused with the
estimate and the limit, instead of growing until the machine runs out of memory."""

from __future__ import annotations

import os

from mbmarl.errors import INT_LIMIT, MbmarlError

__all__ = ["INT_LIMIT", "check_memory", "joint_input_bytes", "rows_bytes", "trials_bytes"]

FRACTION = 0.5  # of this machine's memory that one job may plan to use


def machine_memory() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def _gib(n: float) -> str:
    return f"{n / (1 << 30):.3g} GiB"


def check_memory(nbytes: float, what: str) -> None:
    limit = FRACTION * machine_memory()
    if nbytes > limit:
        raise MbmarlError(
            f"{what} needs about {_gib(nbytes)} of memory, more than the limit of {_gib(limit)} "
            f"(half of this machine's {_gib(machine_memory())})"
        )


def rows_bytes(episodes: int, steps: int, agents: int, obs_dim: int = 4) -> float:
    """Collected transitions: obs, next_obs, action, reward, flags and indices per agent-step."""
    return float(episodes) * steps * agents * (8 * obs_dim + 24)


def trials_bytes(trials: int, seeds: int, agents: int, obs_dim: int = 4) -> float:
    """Vmapped episodes: per trial its key, the env state and a controller state per agent."""
    return float(trials) * seeds * (64 + agents * (16 * obs_dim + 512))


def joint_input_bytes(agents: int, obs_dim: int = 4, hidden: int = 256) -> float:
    """Per-agent networks over all agents' states (selectors, critics): weights, targets and
    Adam states of an [n * D, hidden] input layer for each of n agents."""
    return float(agents) * agents * obs_dim * hidden * 4 * 4
