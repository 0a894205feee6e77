"""One cell of the reproduction: one (configuration, seed), run whole and reduced to numbers.

A cell is keyed by its resolved configuration (every default filled in), its seed, its kind and
the project's version, so a cell made under any other setting is never reused. A ``run`` cell
is the main job for one seed (:func:`mbmarl.pipeline.job.execute`); an ``embedded`` cell also
exports its policies and times them as the paper's embedded test (:mod:`mbmarl.deploy.bench`);
a ``transfer`` cell also evaluates its controllers in other worlds than it trained in.

Cells share what the protocol allows and nothing more: the data set of a (environment, agents,
collection settings, seed) and the behavior set of that data set under given offline settings
are kept in ``cache/`` and linked into every cell that asks for the same ones.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from mbmarl import __version__
from mbmarl.artifacts.files import plain_dir
from mbmarl.artifacts.folders import dumps, name_lock
from mbmarl.support.errors import InputError
from mbmarl.support.names import BELIEF_VALUE, INFOTAXIS

# Options added after cells were committed, left out of a cell's key while at their default,
# so that adding an option does not orphan the finished cells of every study.
ADDED_LATER = (("eval_at",), ("offline", "epoch_batches"), (INFOTAXIS, "prior_contrast"),
               (INFOTAXIS, "before_detection"), (INFOTAXIS, "on_misfit"),
               (INFOTAXIS, "misfit_below"), (INFOTAXIS, "misfit_after"),
               (BELIEF_VALUE, "before_hit"), (BELIEF_VALUE, "after_found"))
# Options added with a new default, left out of the key at the value that reproduces the cells
# made before them (the studies that ran those cells give that value in their plans).
ADDED_AT_OLD_VALUE = {(INFOTAXIS, "amplitude"): "prior"}  # the model before issue 34


def _drop_added_at_default(resolved: dict) -> dict:
    from mbmarl.pipeline.run_config import RunConfig

    default = RunConfig().to_dict()
    for path in ADDED_LATER:
        node, base = resolved, default
        for k in path[:-1]:
            node, base = node.get(k, {}), base.get(k, {})
        if path[-1] in node and node[path[-1]] == base.get(path[-1]):
            del node[path[-1]]
    for (*head, last), old in ADDED_AT_OLD_VALUE.items():
        node = resolved
        for k in head:
            node = node.get(k, {})
        if node.get(last) == old:
            del node[last]
    return resolved


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Cell:
    kind: str  # "run", "embedded" or "transfer"
    config: dict  # RunConfig options (seeds and seed are set from ``seed``)
    seed: int
    extra: dict = field(default_factory=dict)  # e.g. the embedded test's missions

    def resolved(self) -> dict:
        """The resolved configuration, less the sections of algorithms the cell does not run
        (they cannot change its result, and a new algorithm must not orphan finished cells)."""
        from mbmarl.algos import registry
        from mbmarl.pipeline.run_config import RunConfig

        cfg = RunConfig.from_dict({**self.config, "seed": self.seed, "seeds": 1, "name": "cell"})
        chosen = cfg.chosen()
        used = {a.config_section for a in chosen}
        if {a.name for a in chosen} & {registry.MBMARL, registry.RANDOM_SWITCH}:
            # a selector's candidates act with their own sections ([infotaxis]): they count
            picks = cfg.section(registry.get(registry.MBMARL)).behaviors
            used |= {registry.get(n).config_section for n in picks if n in registry.names()}
        return _drop_added_at_default({k: v for k, v in cfg.to_dict().items()
                                       if k not in registry.sections() or k in used})

    @property
    def key(self) -> str:
        return digest({"version": __version__, "kind": self.kind, "config": self.resolved(),
                       "seed": self.seed, "extra": self.extra})

    def to_dict(self) -> dict:
        return {"kind": self.kind, "config": self.config, "seed": self.seed, "extra": self.extra}

    def written_as(self) -> list[dict]:
        """The forms a finished file of this cell may hold: :meth:`to_dict`, and, where the
        plan names an option at the value that reproduces cells made before it existed
        (:data:`ADDED_AT_OLD_VALUE`), the same without it (how those cells were written)."""
        d = json.loads(dumps(self.to_dict()))
        old = json.loads(dumps(self.to_dict()))
        for (*head, last), value in ADDED_AT_OLD_VALUE.items():
            node = old["config"]
            for k in head:
                node = node.get(k) if isinstance(node, dict) else None
            if isinstance(node, dict) and node.get(last) == value:
                del node[last]
                if not node and len(head) == 1:
                    del old["config"][head[0]]
        return [d] if old == d else [d, old]

    @classmethod
    def from_dict(cls, d: dict) -> Cell:
        return cls(d["kind"], d["config"], d["seed"], d.get("extra", {}))


def _link_cached(cache: Path, key: str, target: Path) -> bool:
    src = cache / key
    if src.is_dir() and not src.is_symlink():  # a link there is not ours to share
        target.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(src.resolve(), target, target_is_directory=True)
        return True
    return False


def _store(cache: Path, key: str, src: Path) -> None:
    dst = cache / key
    if os.path.lexists(dst) or not src.is_dir() or src.is_symlink():
        return
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.part-", dir=plain_dir(cache)))
    shutil.copytree(src, tmp, dirs_exist_ok=True)
    try:
        os.replace(tmp, dst)
    except OSError:  # another worker stored it first
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def _partial(cache: Path, key: str):
    """The cell's own folder, ``<cache>/partial/<key>``: kept when the process dies (a study
    cut off by the end of a session), so the next run of the cell continues from its phases,
    checkpoints and finished evaluations (the same numbers as a run never stopped: tested);
    removed once the cell's result is made. One process at a time holds it."""
    root = plain_dir(plain_dir(cache) / "partial")
    with name_lock(root, key):
        tmp = root / key
        if os.path.lexists(tmp) and (tmp.is_symlink() or not tmp.is_dir()):
            raise InputError(f"{tmp}: not a folder of this study's (a link or a file)")
        tmp.mkdir(exist_ok=True)
        yield tmp
        shutil.rmtree(tmp)


def run_cell(cell: Cell, cache_dir, log=print) -> dict:
    """Run one cell; returns its result (JSON-able numbers only)."""
    import numpy as np

    from mbmarl.artifacts.data import load_dataset
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline.behaviors import behavior_action_distributions, load_behaviors
    from mbmarl.pipeline.folder import RunFolder
    from mbmarl.pipeline.job import execute
    from mbmarl.pipeline.run_config import RunConfig

    cfg = RunConfig.from_dict({**cell.config, "seed": cell.seed, "seeds": 1, "name": "cell"})
    cfg.validate()
    algos = cfg.chosen()
    spec = cfg.env_spec().to_dict()
    cache = Path(cache_dir)
    data_key = digest({"v": __version__, "env": spec, "collect": cfg.to_dict()["collect"],
                       "seed": cell.seed})
    beh_key = digest({"data": data_key, "offline": cfg.to_dict()["offline"]})
    with _partial(cache, cell.key) as tmp:
        folder = RunFolder(Path(tmp) / "run")
        s = cell.seed
        needs_behaviors = any("behaviors" in a.needs for a in algos)
        if needs_behaviors:
            for shared, key, where in (("datasets", data_key, folder.dataset(s)),
                                       ("behaviors", beh_key, folder.behaviors(s))):
                if not os.path.lexists(where):  # a resumed cell has its own already
                    _link_cached(cache / shared, key, where)
        summary = execute(cfg, algos, folder, log)
        summary.pop("seconds", None)  # a cell's result is its numbers, the same on every rerun
        result = {"summary": summary, "algorithms": {}}
        online = {}
        for line in folder.online_jsonl.read_text().splitlines():
            row = json.loads(line)
            online.setdefault(row["algo"], []).append(row)
        evaluation = json.loads(folder.eval_json.read_text())
        milestones = folder.read_milestones()
        for a in algos:
            rows = sorted(online.get(a.name, []), key=lambda r: r["episode"])
            result["algorithms"][a.name] = {
                "final_avg_reward": summary["algorithms"][a.name].get("final_avg_reward",
                                                                      {}).get("mean"),
                "curve": [r["avg_reward"] for r in rows],
                "success_curve": [r["success_any"] for r in rows],
                **_protocol_row(evaluation[a.name][0]),
            }
            if a.name in milestones:  # eval_at: {episodes: that moment's protocol row}
                result["algorithms"][a.name]["milestones"] = {
                    k: v[0] for k, v in milestones[a.name].items()}
        if needs_behaviors:
            ds = load_dataset(folder.dataset(s))
            result["collection_curve"] = [float(x) for x in np.asarray(ds["episode_avg_reward"])]
            bs = load_behaviors(folder.behaviors(s))
            result["behaviors"] = {k: bs.info.get(k) for k in (
                "chosen", "rewards", "scores", "pool_rewards", "pool_success_rate",
                "noise_scales", "noise_agreement", "bcq_success_rate", "mean_pairwise_kl")}
            env = make_env(cfg.env_spec())
            states = int(cell.extra.get("action_states", 2000))
            dist = behavior_action_distributions(bs, env, states, seed=s)
            result["action_distribution"] = np.asarray(dist).tolist()
            _store(cache / "datasets", data_key, folder.dataset(s))
            _store(cache / "behaviors", beh_key, folder.behaviors(s))
        if cell.kind == "embedded":
            result["embedded"] = _embedded(folder, cell, Path(tmp) / "bundle", log)
        if cell.kind == "transfer":
            result["worlds"] = _transfer(folder, cell, log)
    return json.loads(dumps(result))  # strict JSON (no NaN) or an error now, not at report time


PROTOCOL_KEYS = ("trials", "successes", "success_rate", "agent_success_rate", "mean_steps",
                 "median_steps", "avg_reward", "revisit_fraction", "censored_steps",
                 "first_censored_steps", "survival")


# the only text in a result outside its summary: the embedded test's names (list items skipped)
TEXT = {("embedded", "bundle"), ("embedded", "device"), ("embedded", "paper", "device"),
        ("embedded", "results", "runtime")}


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list):
        for v in node:
            yield from _leaves(v, path)
    else:
        yield path, node


def _row_damage(row) -> str | None:
    """What is wrong with a protocol row (:func:`_protocol_row`, its ``explore`` too)."""
    if not isinstance(row, dict):
        return "a protocol row that is not a mapping"
    for k in PROTOCOL_KEYS:
        v = row.get(k)
        if k == "survival" and v is not None and not (
            isinstance(v, list) and not any(isinstance(x, list | dict) for x in v)
        ):
            return "f(t) that is not a list of numbers"
        if k != "survival" and isinstance(v, list | dict):
            return f"{k} that is not a number"
    explore = row.get("explore")
    return None if explore is None else _row_damage(explore)


def result_damage(result: dict) -> str | None:
    """What in a cell's result is not what :func:`run_cell` writes, where the reports read it
    (``None``: nothing): every value outside its summary a number, a flag or ``None`` (a NaN,
    as strict JSON writes it), but for the embedded test's names; every protocol row's numbers
    single numbers and its f(t) a list of them."""
    for path, v in _leaves({k: v for k, v in result.items() if k != "summary"}):
        if not (v is None or isinstance(v, int | float) or path in TEXT):
            return f"{'/'.join(map(str, path))} holds {repr(v)[:20]}, not a number"
    rows = []
    for a in _values(result.get("algorithms")):
        rows += [a, *_values(a.get("milestones") if isinstance(a, dict) else None)]
    for world in _values(result.get("worlds")):
        rows += _values(world) if isinstance(world, dict) else [world]
    return next((why for why in map(_row_damage, rows) if why), None)


def _values(x) -> list:
    return list(x.values()) if isinstance(x, dict) else []


def _protocol_row(ev: dict) -> dict:
    """One seed's evaluation by the protocol: greedy, and ``explore`` with its epsilon."""
    return {**{k: ev.get(k) for k in PROTOCOL_KEYS}, "explore": ev.get("explore")}


def _transfer(folder, cell: Cell, log) -> dict:
    """The run's controllers evaluated in each of ``extra["worlds"]`` (``{label: {"env",
    "field", "split"}}``), ``extra["trials"]`` trials each, on the starts a run in that world
    draws for the seed (so a searcher run there meets the same ones)."""
    from mbmarl.pipeline.job import evaluate_run

    out = {}
    for label, world in cell.extra["worlds"].items():
        log(f"transfer: evaluating in {label}")
        pooled = evaluate_run(folder.root, int(cell.extra["trials"]), log, on=world)
        out[label] = {a: _protocol_row(v["per_seed"][0]) for a, v in pooled.items()}
    return out


def _embedded(folder, cell: Cell, out: Path, log) -> dict:
    from mbmarl.deploy.bench import bench_deploy
    from mbmarl.deploy.bundle import export_bundle
    from mbmarl.deploy.simulate import load_bundle

    export_bundle(folder.root, out, cell.seed)
    e = cell.extra
    return bench_deploy(load_bundle(out), e["missions"], e["comm_loss"], e["switch_interval"],
                        cell.seed, e["timing_missions"], log=log)
