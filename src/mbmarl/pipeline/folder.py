"""The run folder: the one place that knows its layout.

<run>/config.json            the resolved run config and the environment spec
<run>/summary.json           the results table (mean and 95 % CI over seeds)
<run>/metrics/online.jsonl   one row per (algorithm, seed, online episode); online.csv
<run>/metrics/eval.json      evaluation per algorithm and seed
<run>/metrics/milestones.json  with ``eval_at``: the evaluation at those online episodes
<run>/seed_<s>/dataset/      phase 1 data set        seed_<s>/behaviors/   phase 2
<run>/seed_<s>/params.npz    each online learner's trained parameters, under its name
<run>/figures/*.png          online curves with 95 % bands, Fig. 4(a), Fig. 4(b)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path

from mbmarl.artifacts.files import plain_dir
from mbmarl.artifacts.folders import dumps, read_json_dict, write_json
from mbmarl.artifacts.treeio import load_trees, save_trees
from mbmarl.support.errors import InputError

FORMAT = "mbmarl.run"
MILESTONES = "mbmarl.milestones"


class RunFolder:
    def __init__(self, root):
        self.root = Path(root)

    config = property(lambda self: self.root / "config.json")
    summary = property(lambda self: self.root / "summary.json")
    metrics = property(lambda self: self.root / "metrics")
    eval_json = property(lambda self: self.metrics / "eval.json")
    online_jsonl = property(lambda self: self.metrics / "online.jsonl")
    milestones_json = property(lambda self: self.metrics / "milestones.json")
    online_csv = property(lambda self: self.metrics / "online.csv")
    figures = property(lambda self: self.root / "figures")

    def seed_dir(self, seed: int) -> Path:
        return self.root / f"seed_{int(seed)}"

    def dataset(self, seed: int) -> Path:
        return self.seed_dir(seed) / "dataset"

    def behaviors(self, seed: int) -> Path:
        return self.seed_dir(seed) / "behaviors"

    def params(self, seed: int) -> Path:
        return self.seed_dir(seed) / "params.npz"

    checkpoints = property(lambda self: self.root / "checkpoints")

    def checkpoint(self, name: str) -> Path:
        return self.checkpoints / f"{name}.npz"

    def relative(self, path: Path) -> str:
        return str(Path(path).relative_to(self.root))

    # ---- config ----------------------------------------------------------------------------

    def write_config(self, cfg, spec, preset: str | None = None) -> None:
        doc = {"format": FORMAT, "run": cfg.to_dict(), "env_spec": spec.to_dict()}
        if preset is not None:
            doc["preset"] = preset  # what the values were resolved from (they are in "run")
        if self.config.is_file():  # a resume: left as it was when it says the same
            with contextlib.suppress(InputError):
                if read_json_dict(self.config, FORMAT, "run folder") == json.loads(dumps(doc)):
                    return
        write_json(self.config, doc)

    def preset(self) -> str | None:
        """The preset named in config.json, if any."""
        try:
            return read_json_dict(self.config, FORMAT, "run folder").get("preset")
        except InputError:
            return None

    def read_config(self, complete: bool = True):
        """``(RunConfig, EnvSpec)`` as recorded, validated like a new run's (a ``complete``
        run also has every seed's folder)."""
        from mbmarl.envs.registry import EnvSpec
        from mbmarl.pipeline.run_config import RunConfig

        if not self.config.is_file():
            raise InputError(f"{self.root}: not a run folder (no config.json)")
        saved = read_json_dict(self.config, FORMAT, "run folder")
        if not isinstance(saved.get("run"), dict):
            raise InputError(f"{self.config}: holds no run config")
        try:
            cfg = RunConfig.from_dict(saved["run"])
            cfg.validate()
        except InputError as exc:
            raise InputError(f"{self.config}: {exc}") from None
        spec = EnvSpec.from_dict(saved.get("env_spec"), f"{self.config}: env_spec")
        if spec != dataclasses.replace(cfg.env_spec(), field_hash=spec.field_hash):
            raise InputError(f"{self.config}: env_spec does not match the run config")
        per_seed = any(a.learns_online or "behaviors" in a.needs for a in cfg.chosen())
        for s in cfg.seed_list if complete and per_seed else []:
            if not self.seed_dir(s).is_dir():
                raise InputError(f"{self.root}: seed_{s}/ is missing")
        return cfg, spec

    # ---- evaluations at checkpoints of the online phase (``eval_at``) ----------------------

    def read_milestones(self) -> dict:
        """``{algo: {episodes: [protocol row per seed]}}`` made so far (empty: none)."""
        if not self.milestones_json.is_file():
            return {}
        doc = read_json_dict(self.milestones_json, MILESTONES, "milestones file")
        got = doc.get("milestones")
        if not isinstance(got, dict) or not all(isinstance(v, dict) for v in got.values()):
            raise InputError(f"{self.milestones_json}: damaged (no milestones mapping)")
        return got

    def write_milestones(self, milestones: dict) -> None:
        plain_dir(self.metrics)
        write_json(self.milestones_json, {"format": MILESTONES, "milestones": milestones})

    # ---- trained parameters ----------------------------------------------------------------

    def save_params(self, seed: int, trees: dict) -> None:
        if trees:
            plain_dir(self.seed_dir(seed))
            save_trees(self.params(seed), **trees)

    def load_params(self, seed: int, names: list[str]) -> dict:
        if not names:
            return {}
        return dict(zip(names, load_trees(self.params(seed), *names), strict=True))
