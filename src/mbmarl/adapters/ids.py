"""The Gymnasium ids, registered the moment both ``mbmarl`` and ``gymnasium`` are imported,
in either order, without importing either for the other: ``import mbmarl`` stays as light as
the command line needs, and ``gymnasium.make("mbmarl/Plume-v0")`` works after ``import mbmarl``
alone (the environment's module is imported by the id's entry point, at ``make``)."""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

IDS = {"mbmarl/Plume-v0": "plume", "mbmarl/Grid-v0": "grid", "mbmarl/TwoRegion-v0": "two-region"}
MODULE = "mbmarl.adapters.gymnasium"


def register() -> None:
    import gymnasium as gym

    for env_id, name in IDS.items():
        if env_id not in gym.registry:
            # entry points by name, so a spec serialises (Minari stores it)
            gym.register(env_id, entry_point=f"{MODULE}:MbmarlEnv",
                         vector_entry_point=f"{MODULE}:MbmarlVectorEnv",
                         kwargs={"name": name}, disable_env_checker=True)


class _ThenRegister(importlib.abc.Loader):
    """Gymnasium's own loader, then :func:`register`."""

    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module):
        self.loader.exec_module(module)
        register()


class _WhenGymnasiumIsImported(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # once, and never in the way of the real finders
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _ThenRegister(spec.loader)
        return spec


def register_when_imported() -> None:
    if "gymnasium" in sys.modules:
        register()
    elif not any(isinstance(f, _WhenGymnasiumIsImported) for f in sys.meta_path):
        sys.meta_path.insert(0, _WhenGymnasiumIsImported())
