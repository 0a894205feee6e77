"""mbmarl: Multi-Behavior Multi-Agent Reinforcement Learning for informed search."""

from mbmarl.adapters.ids import register_when_imported
from mbmarl.support.errors import InputError

__version__ = "0.2.0"
__all__ = ["InputError", "__version__", "make"]


def make(name: str = "plume", **options):
    """A JAX environment by its registered name (``plume``, ``plume-family``, ``grid``,
    ``two-region`` with ``scenario=``), with ``agents``, ``max_steps``, ``field``,
    ``step_size``, ``detection_range``: pure ``reset`` / ``step`` over a stacked agent axis."""
    from mbmarl.adapters.common import make as make_env

    return make_env(name, **options)


register_when_imported()  # gymnasium.make("mbmarl/Plume-v0") after `import mbmarl` alone
