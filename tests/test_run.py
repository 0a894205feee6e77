"""``mbmarl run`` end to end on a tiny config, the run folder, ``mbmarl evaluate``, configs."""

import contextlib
import dataclasses
import json
import sys
import typing

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos import registry
from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, RANDOM, RECURRENT, REINFORCE
from mbmarl.cli.run import resolve_run_config
from mbmarl.pipeline import RunConfig
from mbmarl.pipeline.offline import file_hash
from mbmarl.settings import config_files as C
from mbmarl.support.errors import InputError

TINY = [
    "--env",
    "grid",
    "--agents",
    "2",
    "--max-steps",
    "25",
    "--seeds",
    "2",
    "--collect-episodes",
    "4",
    "--online-episodes",
    "4",
    "--eval-trials",
    "3",
    "--set",
    "chunk=2",
    "--set",
    "collect.hidden=[16]",
    "--set",
    "collect.batch_size=8",
    "--set",
    "collect.learning_starts=16",
    "--set",
    "offline.bcq.hidden=[16]",
    "--set",
    "offline.pool_size=4",
    "--set",
    "offline.replicas=2",
    "--set",
    "offline.resn_every=1",
    "--set",
    "offline.eval_episodes=2",
    "--set",
    "offline.test_states=50",
    "--set",
    "offline.bcq_eval_episodes=2",
    "--set",
    "offline.bcq.batch_size=16",
    "--set",
    "selector.hidden=[16]",
    "--set",
    "selector.batch_size=8",
    "--set",
    "maac.actor_hidden=[8]",
    "--set",
    "maac.critic_hidden=[8, 8]",
    "--set",
    "maac.learning_starts=8",
    "--set",
    "maac.batch_size=8",
    "--set",
    "maac.train_every=2",
    "--set",
    "reinforce.hidden=16",
    "--set",
    "recurrent.hidden=8",
    "--set",
    "algorithms=[mbmarl, bcq, maac, reinforce, recurrent]",
]


# ---- every config field reaches the code ------------------------------------------------------


def config_classes() -> dict:
    """``{dotted prefix: config class}`` of every section a run config holds."""
    out = {}

    def walk(cls, prefix):
        out[prefix] = cls
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name], f"{prefix}{f.name}.")

    walk(RunConfig, "")
    for name, cls in registry.sections().items():
        walk(cls, f"{name}.")
    return out


def leaf_fields() -> dict:
    """``{dotted option: (config class, field name)}`` for every option that holds a value."""
    out = {}
    for prefix, cls in config_classes().items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name != "sections" and not dataclasses.is_dataclass(hints[f.name]):
                out[prefix + f.name] = (cls, f.name)
    return out


# reads by these functions do not count as use: checking, hashing, copying, printing a config
NOT_USE = {"validate", "__eq__", "__hash__", "__repr__", "_asdict_inner", "asdict", "to_dict",
           "replace", "__init__", "__post_init__", "__setattr__"}


@contextlib.contextmanager
def config_reads():
    """Record every (config class, field) the code reads while the block runs."""
    reads = set()
    classes = {cls for cls, _ in leaf_fields().values()}
    for cls in classes:
        names = {f.name for f in dataclasses.fields(cls)}

        def spy(self, name, _cls=cls, _names=names):
            if name in _names and sys._getframe(1).f_code.co_name not in NOT_USE:
                reads.add((_cls, name))
            return object.__getattribute__(self, name)

        cls.__getattribute__ = spy
    try:
        yield reads
    finally:
        for cls in classes:
            del cls.__getattribute__


@pytest.fixture(scope="module")
def traced_run(tmp_path_factory):
    """The tiny run, recording which config fields the code reads (caches emptied first, so
    nothing is skipped because an earlier test built the same program)."""
    from mbmarl.algos import bcq, dqn
    from mbmarl.pipeline import phases

    for cached in (bcq.make_bcq_trainer, dqn._cached_collect, phases._cached_trainer):
        cached.cache_clear()
    root = tmp_path_factory.mktemp("runs")
    with config_reads() as reads:
        rc = cli.main(["run", *TINY, "--runs-dir", str(root), "--name", "tiny", "--json"])
    assert rc == 0
    return root / "tiny", reads


@pytest.fixture(scope="module")
def run_dir(traced_run):
    return traced_run[0]


def test_every_config_field_is_read_by_the_run(traced_run):
    _, reads = traced_run
    unused = [path for path, key in leaf_fields().items() if key not in reads]
    assert not unused, f"options nothing reads: {unused}"


ALTERNATIVES = {"name": "other", "env": "grid", "field": "leak.npz", "policy": "random",
                "offline.bcq.target": "double", "selector.target": "max",
                "algorithms": [BCQ, MAAC], "offline.epochs": 7,
                "selector.behaviors": ["behaviors", BCQ]}


def _other_value(path, cls, name):
    if path in ALTERNATIVES:
        return ALTERNATIVES[path]
    if name in ALTERNATIVES:
        return ALTERNATIVES[name]
    default = next(f for f in dataclasses.fields(cls) if f.name == name).default
    if isinstance(default, bool):
        return not default
    if isinstance(default, int):
        return default + 1
    if isinstance(default, float):
        return default / 2 if default else 0.5
    if isinstance(default, tuple):
        return [max(1, x // 2) for x in default]
    return "bogus"


@pytest.mark.parametrize("path", sorted(leaf_fields()))
def test_every_option_is_set_through_set_or_rejected_by_name(path):
    cls, name = leaf_fields()[path]
    value = _other_value(path, cls, name)
    args = cli.build_parser().parse_args(["run", "--set", f"{path}={json.dumps(value)}"])
    try:
        cfg = resolve_run_config(args)
    except InputError as exc:
        assert name in str(exc)
        return
    node = cfg
    *sections, leaf = path.split(".")
    for part in sections:
        node = cfg.sections[part] if node is cfg and part in cfg.sections else getattr(node, part)
    got = getattr(node, leaf)
    assert (list(got) if isinstance(got, tuple) else got) == value


def test_run_folder_holds_everything(run_dir):
    for rel in (
        "config.json",
        "summary.json",
        "metrics/online.jsonl",
        "metrics/online.csv",
        "metrics/eval.json",
        "seed_0/dataset/metadata.json",
        "seed_1/behaviors/behaviors.json",
        "seed_0/params.npz",
        "figures/online_avg_reward.png",
        "figures/fig4b_collection_vs_mbmarl.png",
        "figures/fig4a_behaviors_seed0.png",
    ):
        assert (run_dir / rel).is_file(), rel
    assert not list(run_dir.parent.glob("*.part"))
    assert json.loads((run_dir / "config.json").read_text())["preset"] == "paper"
    made = json.loads((run_dir / "seed_1/behaviors/behaviors.json").read_text())["provenance"]
    assert made["dataset"] == "seed_1/dataset"
    assert made["dataset_hash"] == file_hash(run_dir / "seed_1/dataset/transitions.npz")


def test_summary_has_every_algorithm_with_cis(run_dir):
    s = json.loads((run_dir / "summary.json").read_text())
    assert set(s["algorithms"]) == {MBMARL, BCQ, MAAC, REINFORCE, RECURRENT}
    for row in s["algorithms"].values():
        assert len(row["final_avg_reward"]["per_seed"]) == 2
        assert 0.0 <= row["success_rate"]["mean"] <= 1.0
        assert row["final_avg_reward"]["ci95"] >= 0
        # the protocol: greedy and with epsilon on actions, the same numbers for both
        assert row["explore"]["epsilon"] == s["eval_epsilon"] == 0.05
        for key in ("success_rate", "agent_success_rate", "mean_steps", "median_steps",
                    "revisit_fraction"):
            assert len(row[key]["per_seed"]) == len(row["explore"][key]["per_seed"]) == 2
        assert row["agent_success_rate"]["mean"] <= row["success_rate"]["mean"] + 1e-9
        assert 0 <= row["revisit_fraction"]["mean"] <= 1


def test_online_metrics_rows_per_algorithm_seed_episode(run_dir):
    rows = [json.loads(x) for x in (run_dir / "metrics/online.jsonl").read_text().splitlines()]
    assert len(rows) == 5 * 2 * 4  # algorithms x seeds x online episodes
    for r in rows:
        assert r["episode_length"] <= 25
        assert len(r["success"]) == 2
        assert (r["steps_to_find"] is None) == (not r["success_any"])


def test_same_seed_same_numbers(run_dir, tmp_path):
    # a subset of the algorithms is enough: every algorithm draws from its own seed's keys
    again = [*TINY, "--set", "algorithms=[bcq, reinforce, recurrent]"]
    rc = cli.main(["run", *again, "--runs-dir", str(tmp_path), "--name", "again", "--json"])
    assert rc == 0
    a = json.loads((run_dir / "summary.json").read_text())["algorithms"]
    b = json.loads((tmp_path / "again/summary.json").read_text())["algorithms"]
    assert set(b) == {BCQ, REINFORCE, RECURRENT}
    for algo in b:
        assert a[algo]["final_avg_reward"]["per_seed"] == b[algo]["final_avg_reward"]["per_seed"]
        assert a[algo]["success_rate"]["per_seed"] == b[algo]["success_rate"]["per_seed"]


def test_evaluate_reloads_the_run(run_dir, capsys):
    rc = cli.main(["evaluate", str(run_dir), "--trials", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(out) == {MBMARL, BCQ, MAAC, REINFORCE, RECURRENT}
    for v in out.values():
        assert v["trials"] == 6 and 0 <= v["successes"] <= 6
        assert set(v) >= {"trials", "successes", "success_rate", "mean_steps"}
    saved = json.loads((run_dir / "metrics/eval.json").read_text())
    assert {a: v["per_seed"] for a, v in out.items()} == saved  # the same starts, the same runs
    rc = cli.main(["evaluate", str(run_dir), "--trials", "3", "--epsilon", "0", "--json"])
    greedy = json.loads(capsys.readouterr().out)
    assert rc == 0 and all("explore" not in v for v in greedy.values())
    assert {a: v["successes"] for a, v in greedy.items()} == {
        a: v["successes"] for a, v in out.items()}


def test_trained_run_exports_to_a_bundle_that_flies_like_the_controller(run_dir, tmp_path,
                                                                          capsys):
    """run -> export onnx -> deploy simulate: at p = 0.5 the robot runtime flies the trained
    JAX controller's evaluation episodes (the simulated link draws what the controller's does)."""
    from mbmarl.algos.selector import mbmarl_controller
    from mbmarl.core.loop import phase_key
    from mbmarl.core.rollout import run_trials
    from mbmarl.deploy.bundle import load_trained

    out = tmp_path / "bundle"
    assert cli.main(["export", "onnx", str(run_dir), "--seed", "1", "--out", str(out),
                     "--json"]) == 0
    meta = json.loads(capsys.readouterr().out)
    assert meta["seed"] == 1 and "selector_agent_1.onnx" in meta["files"]
    assert cli.main(["deploy", "simulate", str(out), "--missions", "4", "--comm-loss", "0.5",
                     "--seed", "1", "--json"]) == 0
    flown = json.loads(capsys.readouterr().out)
    _, _, env, _, bs, sel, scfg = load_trained(run_dir, seed=1)
    ctl = mbmarl_controller(sel, bs.arrays(), scfg, 0.5)
    r = run_trials(env, env.default_params(), ctl, phase_key(1, "evaluate"), 4, env.max_steps)
    success = np.asarray(r.success)
    assert flown["successes"] == int(success.any(axis=1).sum())
    assert flown["agent_success_rate"] == pytest.approx(float(success.mean()))
    per_step = np.asarray(r.returns).sum(1) / np.maximum(np.asarray(r.steps).sum(1), 1)
    assert flown["avg_reward"] == pytest.approx(float(per_step.mean()), rel=1e-5)


def test_existing_run_folder_is_refused(run_dir, capsys):
    rc = cli.main(["run", *TINY, "--runs-dir", str(run_dir.parent), "--name", "tiny"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "exists" in err[0]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "comm.loss=2"], "loss"),
        (["--set", "selector.seed=5"], "seed"),
        (["--set", "nonsense=1"], "nonsense"),
        (["--set", "offline.bcq.tau=high"], "tau"),
        (["--seeds", "0"], "seeds"),
        (["--set", "algorithms=[mbmarl, magic]"], "magic"),
        (["--preset", "bogus"], "unknown preset"),
        (["--set", "eval_epsilon=1.5"], "eval_epsilon"),
        (["--set", "offline.filter=best"], "filter"),
        (["--set", "offline.noise_agreement=1"], "noise_agreement"),
    ],
)
def test_bad_run_options_give_one_line_and_exit_2(args, needle, tmp_path, capsys):
    rc = cli.main(["run", "--runs-dir", str(tmp_path), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not any(tmp_path.iterdir())


def test_config_files_toml_and_yaml_with_overrides(tmp_path):
    (tmp_path / "c.toml").write_text(
        "seeds = 5\n[comm]\nloss = 0.2\n[offline.bcq]\ntau = 0.5\n[maac]\ntrain_every = 3\n"
    )
    (tmp_path / "c.yaml").write_text(
        "seeds: 5\ncomm:\n  loss: 0.2\noffline:\n  bcq:\n    tau: 0.5\nmaac:\n  train_every: 3\n"
    )
    for name in ("c.toml", "c.yaml"):
        data = C.load_config_file(tmp_path / name)
        C.merge(data, *C.parse_override("selector.switch_interval=20"))
        cfg = RunConfig.from_dict(data)
        assert cfg.seeds == 5 and cfg.comm.loss == 0.2 and cfg.sections[MAAC].train_every == 3
        assert cfg.offline.bcq.tau == 0.5 and cfg.sections["selector"].switch_interval == 20
        assert RunConfig.from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()
        assert cfg.offline.behaviors == RunConfig().offline.behaviors


def test_malformed_config_file_is_an_error(tmp_path):
    (tmp_path / "bad.toml").write_text("seeds = = 3\n")
    with pytest.raises(InputError, match="bad.toml"):
        C.load_config_file(tmp_path / "bad.toml")
    with pytest.raises(InputError, match="must be an integer"):
        RunConfig.from_dict({"seeds": 2.5})


def test_mean_ci_known_answer():
    from mbmarl.core.metrics import mean_ci

    m, h = mean_ci(np.array([1.0, 2.0, 3.0]))
    assert m == pytest.approx(2.0)
    assert h == pytest.approx(4.302652729911275 * 1.0 / np.sqrt(3))


def test_a_preset_applies_first_and_everything_else_overrides_it(tmp_path, monkeypatch):
    from mbmarl.cli import build_parser
    from mbmarl.cli.run import resolve_run_config
    from mbmarl.pipeline import presets

    monkeypatch.setitem(presets.PRESETS, "mine", presets.Preset(
        {"seeds": 2, "comm": {"loss": 0.3}, "offline": {"noise_scale": 0.1}}, "a test preset"))
    (tmp_path / "c.yaml").write_text("comm:\n  loss: 0.7\n")

    def resolve(*argv):
        return resolve_run_config(build_parser().parse_args(["run", *argv]))

    cfg = resolve("--preset", "mine")
    assert (cfg.seeds, cfg.comm.loss, cfg.offline.noise_scale) == (2, 0.3, 0.1)
    cfg = resolve("--preset", "mine", "--config", str(tmp_path / "c.yaml"), "--set", "seeds=4")
    assert (cfg.seeds, cfg.comm.loss, cfg.offline.noise_scale) == (4, 0.7, 0.1)
    assert resolve().to_dict() == RunConfig().to_dict()  # paper: the defaults, exactly
    assert presets.preset_values("paper") == {}


def test_the_library_resolves_a_config_in_layers_and_runs_a_searcher():
    """What the CLI parses goes to the library: preset, then flags' values, then overrides."""
    from mbmarl.envs.registry import env_spec, make_env
    from mbmarl.pipeline.run_config import RunConfig, resolve
    from mbmarl.pipeline.searchers import run_searcher, searchers

    assert resolve().agents == RunConfig().agents
    assert resolve(values={"agents": 2, "seeds": None}).agents == 2  # None: the flag not given
    assert resolve(values={"agents": 2}, overrides=["agents=3"]).agents == 3
    with pytest.raises(InputError):
        resolve(overrides=["agents=0"])
    assert RANDOM in searchers() and MBMARL not in searchers()
    env = make_env(env_spec("grid", None, 2, 20, None, None))
    got = [run_searcher(RANDOM, env, seed=1, trials=3, log=lambda m: None)[0]
           for _ in range(2)]
    assert got[0]["trials"] == 3 and got[0] == got[1]  # the evaluation stream of seed 1
    with pytest.raises(InputError, match="needs concentration"):
        run_searcher(GRADIENT, env, trials=1)
