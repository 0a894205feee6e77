"""mbmarl: Multi-Behavior Multi-Agent Reinforcement Learning for informed search."""

from mbmarl.support.errors import MbmarlError

__version__ = "0.2.0"
__all__ = ["MbmarlError", "__version__"]
