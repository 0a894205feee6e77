"""The main job as a library: config, phases, run folder, report.

The names below load on first use (PEP 562), so that importing one light module of the package
(its config, read by the command line while it builds its parser) does not import JAX."""

from __future__ import annotations

import sys
import types

from mbmarl.support.lazy import lazy_names

_HOMES = {"RunConfig": "mbmarl.pipeline.config", "RunFolder": "mbmarl.pipeline.folder",
          "evaluate_run": "mbmarl.pipeline.run", "resume": "mbmarl.pipeline.run",
          "run": "mbmarl.pipeline.run"}

__all__ = ["RunConfig", "RunFolder", "evaluate_run", "resume", "run"]
__getattr__, __dir__ = lazy_names(__name__, _HOMES, globals(), __all__)


class _Package(types.ModuleType):
    """``mbmarl.pipeline.run`` stays the job (the function), as when this module imported it
    eagerly: the import system's binding of the submodule of that name is replaced by it."""

    def __setattr__(self, name, value):
        if name == "run" and isinstance(value, types.ModuleType):
            value = value.run
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
