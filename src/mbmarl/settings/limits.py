"""Resource estimates checked before any work: a size that cannot fit is refused with the
estimate and the limit, instead of growing until the machine runs out of memory."""

from __future__ import annotations

import os

from mbmarl.support.errors import INT_LIMIT, InputError
from mbmarl.support.npz import NpzMember, npz_members

__all__ = ["INT_LIMIT", "NpzMember", "check_memory", "joint_input_bytes", "missions_bytes",
           "npz_members", "rows_bytes", "trials_bytes"]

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
        raise InputError(
            f"{what} needs about {_gib(nbytes)} of memory, more than the limit of {_gib(limit)} "
            f"(half of this machine's {_gib(machine_memory())})"
        )


def check_disk(nbytes: float, where, what: str) -> None:
    """Refuse work whose output would not fit on the disk that holds ``where``."""
    import shutil

    free = shutil.disk_usage(where).free
    if nbytes > free:
        raise InputError(f"{what} needs about {_gib(nbytes)} of disk, more than the "
                          f"{_gib(free)} free at {where}")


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


def missions_bytes(missions: int, agents: int, steps: int, obs_dim: int = 4,
                   hidden: int = 256) -> float:
    """Missions flown at once by the robot runtime (``deploy simulate``, ``bench deploy``): the
    vmapped episodes, every step's keys and link arrivals, each agent's last-received states of
    all agents, and one network's inputs and activations over the batch."""
    per_mission = (trials_bytes(1, 1, agents, obs_dim) + (24 + agents * agents) * steps
                   + agents * agents * 4 * obs_dim + 8 * (agents * obs_dim + hidden))
    return float(missions) * per_mission


# ---- networks and replay buffers (every size knob of a config, checked in its validate) -----

OBS_DIM, NUM_ACTIONS = 4, 6  # the largest of the environments (the plume's), where unknown


def mlp_bytes(sizes, copies: int = 4) -> float:
    """Float32 weights and biases of an MLP of layer ``sizes`` (input, hidden..., output),
    ``copies`` times: the parameters, a target copy and Adam's two moments."""
    sizes = [int(s) for s in sizes]
    return float(sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=False))) * 4 * copies


def batch_bytes(batch: int, sizes) -> float:
    """The activations and their gradients of one update on ``batch`` rows (online, target)."""
    return float(batch) * sum(int(s) for s in sizes) * 4 * 4


def buffer_bytes(capacity: int, floats_per_item: int, buffers: int = 1) -> float:
    """Replay buffers of ``capacity`` items of ``floats_per_item`` 4-byte numbers each."""
    return float(capacity) * floats_per_item * 4 * buffers
