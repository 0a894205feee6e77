"""The run folder: the one place that knows its layout.

<run>/config.json            the resolved run config and the environment spec
<run>/summary.json           the results table (mean and 95 % CI over seeds)
<run>/metrics/online.jsonl   one row per (algorithm, seed, online episode); online.csv
<run>/metrics/eval.json      evaluation per algorithm and seed
<run>/seed_<s>/dataset/      phase 1 data set        seed_<s>/behaviors/   phase 2
<run>/seed_<s>/params.npz    each online learner's trained parameters, under its name
<run>/figures/*.png          online curves with 95 % bands, Fig. 4(a), Fig. 4(b)
"""

from __future__ import annotations

import json
from pathlib import Path

from mbmarl.errors import MbmarlError
from mbmarl.folders import write_json
from mbmarl.treeio import load_trees, save_trees

FORMAT = "mbmarl.run"


class RunFolder:
    def __init__(self, root):
        self.root = Path(root)

    config = property(lambda self: self.root / "config.json")
    summary = property(lambda self: self.root / "summary.json")
    metrics = property(lambda self: self.root / "metrics")
    eval_json = property(lambda self: self.metrics / "eval.json")
    online_jsonl = property(lambda self: self.metrics / "online.jsonl")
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

    def relative(self, path: Path) -> str:
        return str(Path(path).relative_to(self.root))

    # ---- config ----------------------------------------------------------------------------

    def write_config(self, cfg, spec) -> None:
        write_json(
            self.config, {"format": FORMAT, "run": cfg.to_dict(), "env_spec": spec.to_dict()}
        )

    def read_config(self):
        """``(RunConfig, EnvSpec)`` as recorded, validated like a new run's."""
        from mbmarl.envs.registry import EnvSpec
        from mbmarl.pipeline.config import RunConfig

        if not self.config.is_file():
            raise MbmarlError(f"{self.root}: not a run folder (no config.json)")
        try:
            saved = json.loads(self.config.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MbmarlError(f"{self.config}: malformed JSON ({exc})") from None
        if not isinstance(saved, dict) or not isinstance(saved.get("run"), dict):
            raise MbmarlError(f"{self.config}: not an mbmarl run config")
        cfg = RunConfig.from_dict(saved["run"])
        cfg.validate()
        return cfg, EnvSpec.from_dict(saved.get("env_spec"), f"{self.config}: env_spec")

    # ---- trained parameters ----------------------------------------------------------------

    def save_params(self, seed: int, trees: dict) -> None:
        if trees:
            self.seed_dir(seed).mkdir(parents=True, exist_ok=True)
            save_trees(self.params(seed), **trees)

    def load_params(self, seed: int, names: list[str]) -> dict:
        if not names:
            return {}
        return dict(zip(names, load_trees(self.params(seed), *names), strict=True))
