"""The main job as a library: config, phases, run folder, report.

The names below load on first use (PEP 562), so that importing one light module of the package
(its config, read by the command line while it builds its parser) does not import JAX."""

from __future__ import annotations

from mbmarl.support.lazy import lazy_names

_HOMES = {"RunConfig": "mbmarl.pipeline.run_config", "RunFolder": "mbmarl.pipeline.folder",
          "evaluate_run": "mbmarl.pipeline.job", "resume": "mbmarl.pipeline.job",
          "run": "mbmarl.pipeline.job"}

__all__ = ["RunConfig", "RunFolder", "evaluate_run", "resume", "run"]
__getattr__, __dir__ = lazy_names(__name__, _HOMES, globals(), __all__)
