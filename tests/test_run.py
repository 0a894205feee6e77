"""``mbmarl run`` end to end on a tiny config, the run folder, ``mbmarl evaluate``, configs."""

import json

import numpy as np
import pytest

from mbmarl import cli
from mbmarl import config as C
from mbmarl.errors import MbmarlError
from mbmarl.pipeline import RunConfig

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
    "algorithms=[mbmarl, bcq, maac, reinforce]",
]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    rc = cli.main(["run", *TINY, "--runs-dir", str(root), "--name", "tiny", "--json"])
    assert rc == 0
    return root / "tiny"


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


def test_summary_has_every_algorithm_with_cis(run_dir):
    s = json.loads((run_dir / "summary.json").read_text())
    assert set(s["algorithms"]) == {"mbmarl", "bcq", "maac", "reinforce"}
    for row in s["algorithms"].values():
        assert len(row["final_avg_reward"]["per_seed"]) == 2
        assert 0.0 <= row["success_rate"]["mean"] <= 1.0
        assert row["final_avg_reward"]["ci95"] >= 0


def test_online_metrics_rows_per_algorithm_seed_episode(run_dir):
    rows = [json.loads(x) for x in (run_dir / "metrics/online.jsonl").read_text().splitlines()]
    assert len(rows) == 4 * 2 * 4
    for r in rows:
        assert r["episode_length"] <= 25
        assert len(r["success"]) == 2
        assert (r["steps_to_find"] is None) == (not r["success_any"])


def test_same_seed_same_numbers(run_dir, tmp_path):
    # a subset of the algorithms is enough: every algorithm draws from its own seed's keys
    again = [*TINY, "--set", "algorithms=[bcq, reinforce]"]
    rc = cli.main(["run", *again, "--runs-dir", str(tmp_path), "--name", "again", "--json"])
    assert rc == 0
    a = json.loads((run_dir / "summary.json").read_text())["algorithms"]
    b = json.loads((tmp_path / "again/summary.json").read_text())["algorithms"]
    assert set(b) == {"bcq", "reinforce"}
    for algo in b:
        assert a[algo]["final_avg_reward"]["per_seed"] == b[algo]["final_avg_reward"]["per_seed"]
        assert a[algo]["success_rate"]["per_seed"] == b[algo]["success_rate"]["per_seed"]


def test_evaluate_reloads_the_run(run_dir, capsys):
    rc = cli.main(["evaluate", str(run_dir), "--trials", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(out) == {"mbmarl", "bcq", "maac", "reinforce"}
    for v in out.values():
        assert v["trials"] == 6 and 0 <= v["successes"] <= 6
        assert set(v) >= {"trials", "successes", "success_rate", "mean_steps"}


def test_existing_run_folder_is_refused(run_dir, capsys):
    rc = cli.main(["run", *TINY, "--runs-dir", str(run_dir.parent), "--name", "tiny"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "exists" in err[0]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "selector.comm_loss=2"], "comm_loss"),
        (["--set", "nonsense=1"], "nonsense"),
        (["--set", "offline.bcq.tau=high"], "tau"),
        (["--seeds", "0"], "seeds"),
        (["--set", "algorithms=[mbmarl, magic]"], "magic"),
    ],
)
def test_bad_run_options_give_one_line_and_exit_2(args, needle, tmp_path, capsys):
    rc = cli.main(["run", "--runs-dir", str(tmp_path), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not any(tmp_path.iterdir())


def test_config_files_toml_and_yaml_with_overrides(tmp_path):
    (tmp_path / "c.toml").write_text(
        "seeds = 5\n[selector]\ncomm_loss = 0.2\n[offline.bcq]\ntau = 0.5\n"
    )
    (tmp_path / "c.yaml").write_text(
        "seeds: 5\nselector:\n  comm_loss: 0.2\noffline:\n  bcq:\n    tau: 0.5\n"
    )
    for name in ("c.toml", "c.yaml"):
        data = C.load_config_file(tmp_path / name)
        C.merge(data, *C.parse_override("selector.switch_interval=20"))
        cfg = C.build(RunConfig, data)
        assert cfg.seeds == 5 and cfg.selector.comm_loss == 0.2
        assert cfg.offline.bcq.tau == 0.5 and cfg.selector.switch_interval == 20
        assert cfg.offline.behaviors == RunConfig().offline.behaviors


def test_malformed_config_file_is_an_error(tmp_path):
    (tmp_path / "bad.toml").write_text("seeds = = 3\n")
    with pytest.raises(MbmarlError, match="bad.toml"):
        C.load_config_file(tmp_path / "bad.toml")
    with pytest.raises(MbmarlError, match="must be an integer"):
        C.build(RunConfig, {"seeds": 2.5})


def test_mean_ci_known_answer():
    from mbmarl.metrics import mean_ci

    m, h = mean_ci(np.array([1.0, 2.0, 3.0]))
    assert m == pytest.approx(2.0)
    assert h == pytest.approx(4.302652729911275 * 1.0 / np.sqrt(3))
