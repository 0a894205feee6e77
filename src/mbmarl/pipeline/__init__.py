"""The main job as a library: config, phases, run folder, report."""

from mbmarl.pipeline.config import RunConfig
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run import evaluate_run, resume, run

__all__ = ["RunConfig", "RunFolder", "evaluate_run", "resume", "run"]
