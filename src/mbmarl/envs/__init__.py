"""Environments behind one interface (see :mod:`mbmarl.envs.base`)."""

from mbmarl.envs.base import EnvState, MultiAgentEnv
from mbmarl.envs.grid import GridEnv
from mbmarl.envs.plume import PlumeEnv
from mbmarl.envs.two_region import make_two_region_env

__all__ = ["EnvState", "GridEnv", "MultiAgentEnv", "PlumeEnv", "make_two_region_env"]
