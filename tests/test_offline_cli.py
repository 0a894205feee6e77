"""Phase 2 end to end (train_offline, the behavior-set files) and the collect / offline /
behaviors plot / export minari commands, run in-process on a tiny grid."""

from __future__ import annotations

import contextlib
import io
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.bcq import BCQConfig
from mbmarl.algos.behavior_filter import reward_filter, sample_test_states, select_diverse
from mbmarl.algos.dqn import DQNConfig, collect
from mbmarl.algos.registry import BCQ
from mbmarl.artifacts.data import load_dataset
from mbmarl.envs.grid import GridEnv
from mbmarl.envs.plume import PlumeEnv
from mbmarl.fields import steady_plume
from mbmarl.pipeline.behaviors import load_behaviors, save_behaviors
from mbmarl.pipeline.offline import OfflineConfig, train_offline
from mbmarl.support.errors import InputError

N_BEHAVIORS, POOL, REPLICAS = 2, 4, 2


def small_offline_config(**kw) -> OfflineConfig:
    base = dict(
        bcq=BCQConfig(hidden=(16,), batch_size=16),
        behaviors=N_BEHAVIORS,
        resn_every=1,
        replicas=REPLICAS,
        pool_size=POOL,
        eval_episodes=2,
        test_states=100,
    )
    if "bcq_eval_episodes" in OfflineConfig.__dataclass_fields__:
        base["bcq_eval_episodes"] = 2
    return OfflineConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def env():
    return GridEnv(num_agents=2, size=8, max_steps=30)


@pytest.fixture(scope="module")
def dataset(env):
    cfg = DQNConfig(episodes=3, hidden=(16,), batch_size=8, learning_starts=16, buffer_size=500,
                    chunk=3)
    return collect(env, cfg)[0]


@pytest.fixture(scope="module")
def trained(dataset, env):
    calls = []
    cfg = small_offline_config()
    bs = train_offline(dataset, env, cfg, progress=lambda *a: calls.append(a),
                       provenance={"dataset": "in-memory"})
    return cfg, bs, calls


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


# ---- train_offline ---------------------------------------------------------------------------


def test_behavior_set_shape(trained):
    cfg, bs, _ = trained
    info = bs.info
    assert bs.n == N_BEHAVIORS == info["behaviors"]
    assert info["pool"] == POOL
    assert len(info["pool_rewards"]) == POOL
    assert np.asarray(info["kl_matrix"]).shape == (N_BEHAVIORS, N_BEHAVIORS)
    np.testing.assert_array_equal(np.diag(info["kl_matrix"]), 0.0)
    assert (np.asarray(info["kl_matrix"]) >= 0).all()
    assert len(info["rewards"]) == len(info["klv"]) == N_BEHAVIORS
    assert bs.tau == cfg.bcq.tau
    # stacked Q-networks: one per behavior, same layout as plain BCQ
    for stacked, single in zip(_leaves(bs.q), _leaves(bs.bcq), strict=True):
        assert stacked.shape == (N_BEHAVIORS, *single.shape)


def test_chosen_come_from_the_reward_filter(trained):
    _, bs, _ = trained
    info = bs.info
    kept, chosen = info["reward_filter_kept"], info["chosen"]
    assert set(chosen) <= set(kept)
    assert len(set(chosen)) == len(chosen) == N_BEHAVIORS
    assert all(0 <= i < POOL for i in kept)
    pool_rewards = np.asarray(info["pool_rewards"])
    np.testing.assert_array_equal(kept, reward_filter(pool_rewards, N_BEHAVIORS))
    np.testing.assert_allclose(info["rewards"], pool_rewards[chosen])


def test_chosen_are_the_most_diverse_of_the_kept(trained):
    _, bs, _ = trained
    info = bs.info
    kept = info["reward_filter_kept"]
    pool_kl = np.asarray(info["pool_kl_matrix"])
    assert pool_kl.shape == (POOL, POOL)
    kept_kl = pool_kl[np.ix_(kept, kept)]
    local, klv = select_diverse(kept_kl, N_BEHAVIORS)
    assert [kept[i] for i in local] == info["chosen"]
    np.testing.assert_allclose(info["klv"], klv[local])
    np.testing.assert_allclose(info["pool_klv"], klv)
    np.testing.assert_allclose(info["kl_matrix"], kept_kl[np.ix_(local, local)])


def test_training_history_and_progress(trained):
    cfg, bs, calls = trained
    epochs = cfg.resn_every * -(-POOL // REPLICAS)
    assert len(bs.info["training"]) == epochs
    assert [h["epoch"] for h in bs.info["training"]] == list(range(1, epochs + 1))
    assert all(np.isfinite(h["loss"]) for h in bs.info["training"])
    stages = [c[0] for c in calls]
    assert stages.count("train") == epochs and stages.count("filter") == 2
    assert bs.info["provenance"] == {"dataset": "in-memory"}


def test_behaviors_are_noisy_copies_of_bcq(trained):
    _, bs, _ = trained
    b0, b1 = bs.behavior(0), bs.behavior(1)
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(b0), _leaves(b1), strict=True))
    for i, pool_index in enumerate(bs.info["chosen"]):
        layers = bs.behavior(i)["layers"]
        assert not all(np.array_equal(a["w"], b["w"]) for a, b in zip(layers, bs.bcq["layers"],
                                                                       strict=True))
        if pool_index < POOL - REPLICAS:
            continue  # replicas of an earlier epoch's Q-network
        # the last R&ESN ran after the last epoch: noise around the final (plain BCQ) network
        for layer, plain in zip(layers, bs.bcq["layers"], strict=True):
            np.testing.assert_array_equal(layer["b"], plain["b"])  # R&ESN leaves biases
            m = np.abs(np.asarray(plain["w"])).mean()
            delta = np.abs(np.asarray(layer["w"]) - np.asarray(plain["w"]))
            assert (delta <= m * (1 + 1e-5) + 1e-7).all()


def test_act_gives_valid_actions(trained, env):
    _, bs, _ = trained
    states = sample_test_states(env, env.default_params(), jax.random.PRNGKey(0), 50)
    for i in range(bs.n):
        a = np.asarray(bs.act(i, states))
        assert a.shape == (50,) and ((a >= 0) & (a < env.num_actions)).all()
    # a traced index works as well (the online phase switches behaviors inside jit)
    traced = jax.jit(lambda i: bs.act(i, states))(jnp.int32(1))
    np.testing.assert_array_equal(traced, bs.act(1, states))


def test_save_load_behaviors_round_trip(trained, env, tmp_path):
    _, bs, _ = trained
    out = save_behaviors(bs, tmp_path / "beh")
    assert not (tmp_path / "beh.part").exists()
    back = load_behaviors(out)
    assert back.n == bs.n and back.tau == bs.tau
    for name in ("q", "g", BCQ):
        for x, y in zip(_leaves(getattr(back, name)), _leaves(getattr(bs, name)), strict=True):
            np.testing.assert_array_equal(x, y)
    states = sample_test_states(env, env.default_params(), jax.random.PRNGKey(3), 200)
    for i in range(bs.n):
        np.testing.assert_array_equal(back.act(i, states), bs.act(i, states))
    expected = json.loads(json.dumps(bs.info, default=float))
    assert {k: back.info[k] for k in expected} == expected
    assert back.info["format"] == "mbmarl.behaviors"


def test_save_behaviors_refuses_a_non_empty_folder(trained, tmp_path):
    _, bs, _ = trained
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    with pytest.raises(InputError):
        save_behaviors(bs, tmp_path / "busy")
    assert [p.name for p in (tmp_path / "busy").iterdir()] == ["x"]


@pytest.mark.parametrize("text", ["{broken", "[1, 2]", '{"format": "mbmarl.dataset"}'])
def test_load_behaviors_rejects_bad_metadata(trained, tmp_path, text):
    _, bs, _ = trained
    out = save_behaviors(bs, tmp_path / "beh")
    (out / "behaviors.json").write_text(text)
    with pytest.raises(InputError):
        load_behaviors(out)


def test_load_behaviors_rejects_missing_or_corrupt_arrays(trained, tmp_path):
    _, bs, _ = trained
    with pytest.raises(InputError):
        load_behaviors(tmp_path / "nowhere")
    out = save_behaviors(bs, tmp_path / "beh")
    (out / "behaviors.npz").write_bytes(b"not a zip file")
    with pytest.raises(InputError):
        load_behaviors(out)


@pytest.mark.parametrize(
    "kw", [dict(pool_size=2, behaviors=3), dict(epochs=1), dict(replicas=0),
           dict(temperature=0.0), dict(bcq=BCQConfig(tau=1.5))]
)
def test_offline_config_validation(kw, dataset, env):
    cfg = small_offline_config(**kw)
    with pytest.raises(InputError):
        cfg.validate()
    with pytest.raises(InputError):
        train_offline(dataset, env, cfg)


def test_offline_rejects_a_dataset_of_another_environment(dataset):
    plume = PlumeEnv(steady_plume(extent=(16, 16, 4), spacing=2, source=(8, 8, 2)), 2, max_steps=40)
    with pytest.raises(InputError, match="does not match"):
        train_offline(dataset, plume, small_offline_config())


# ---- the CLI ---------------------------------------------------------------------------------

GRID = ["--env", "grid", "--agents", "2", "--max-steps", "30"]
COLLECT = ["--episodes", "3", "--hidden", "16", "--batch-size", "8", "--learning-starts", "16"]
OFFLINE = ["--behaviors", "2", "--pool-size", "4", "--replicas", "2", "--resn-every", "1",
           "--eval-episodes", "2", "--test-states", "100", "--hidden", "16", "--batch-size", "16"]


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse rejects the command line
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _json_of(rc, out, err):
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """collect -> offline -> behaviors plot -> export minari, each once."""
    root = tmp_path_factory.mktemp("cli")
    paths = {k: root / k for k in ("ds", "beh", "plot.png", "minari")}
    runs = {"paths": paths}
    runs["collect"] = _cli(["collect", *GRID, *COLLECT, "--out", paths["ds"], "--json"])
    if runs["collect"][0] != 0:
        return runs
    extra = []
    if "bcq_eval_episodes" in OfflineConfig.__dataclass_fields__:
        extra = ["--bcq-eval-episodes", "2"]
    runs["offline"] = _cli(["offline", "--dataset", paths["ds"], "--out", paths["beh"],
                            *OFFLINE, *extra, "--json"])
    if runs["offline"][0] != 0:
        return runs
    runs["plot"] = _cli(["behaviors", "plot", paths["beh"], "--out", paths["plot.png"],
                         "--states", "500", "--json"])
    runs["minari"] = _cli(["export", "minari", "--dataset", paths["ds"], "--out",
                           paths["minari"], "--json"])
    return runs


def _step(cli_runs, name):
    if name not in cli_runs or cli_runs[name][0] != 0:
        failed = [k for k, v in cli_runs.items() if k != "paths" and v[0] != 0]
        rc, _, err = cli_runs[failed[0]]
        why = [line for line in err.splitlines() if "error" in line] or err.splitlines()[-1:]
        pytest.fail(f"the {failed[0]} command failed first (exit {rc}): {why}")
    return cli_runs[name]


def test_cli_collect(cli_runs):
    res = _json_of(*_step(cli_runs, "collect"))
    assert {"transitions", "episodes", "mean_return"} <= set(res)
    ds = load_dataset(cli_runs["paths"]["ds"])
    assert res["transitions"] == len(ds) > 0
    assert res["episodes"] == 3 == ds["episode_returns"].shape[0]
    assert res["mean_return"] == pytest.approx(float(ds["episode_returns"].mean()), rel=1e-5)
    assert ds["episode_returns"].shape == (3, 2)
    assert ds.meta["env_spec"]["env"] == "grid" and ds.meta["env_spec"]["agents"] == 2
    assert ds.meta["collector"]["hidden"] == [16]
    assert ds["step"].max() < 30


def test_cli_offline(cli_runs):
    res = _json_of(*_step(cli_runs, "offline"))
    assert {"behaviors", "pool", "rewards", "klv", "kl_matrix"} <= set(res)
    assert res["behaviors"] == 2 and res["pool"] == 4
    assert len(res["rewards"]) == len(res["klv"]) == 2
    assert np.asarray(res["kl_matrix"]).shape == (2, 2)
    bs = load_behaviors(cli_runs["paths"]["beh"])
    assert bs.n == 2
    np.testing.assert_allclose(bs.info["kl_matrix"], res["kl_matrix"])
    np.testing.assert_allclose(bs.info["rewards"], res["rewards"])
    assert bs.info["config"][BCQ]["hidden"] == [16]
    assert bs.info["config"]["pool_size"] == 4 and bs.info["config"]["replicas"] == 2
    assert bs.info["env_spec"]["env"] == "grid"
    assert bs.info["provenance"]["dataset_hash"]


def test_cli_behaviors_plot(cli_runs):
    res = _json_of(*_step(cli_runs, "plot"))
    dist = np.asarray(res["distributions"])
    assert dist.shape == (2, 4)
    np.testing.assert_allclose(dist.sum(1), 1.0, atol=1e-9)
    assert (dist >= 0).all()
    # frequencies over 500 states: multiples of 1/500
    np.testing.assert_allclose(dist * 500, np.round(dist * 500), atol=1e-6)
    assert res["states"] == 500
    assert res["actions"] == GridEnv.action_names
    png = cli_runs["paths"]["plot.png"]
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_export_minari(cli_runs):
    res = _json_of(*_step(cli_runs, "minari"))
    ds = load_dataset(cli_runs["paths"]["ds"])
    assert res["transitions"] == len(ds)
    assert res["episodes"] == sum(1 for _ in ds.trajectories())
    assert res["root"] == str(cli_runs["paths"]["minari"])
    assert (cli_runs["paths"]["minari"] / res["dataset_id"]).is_dir()


def _assert_one_line_error(rc, out, err):
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("mbmarl: error:")
    assert "Traceback" not in err
    assert out == ""


def test_cli_offline_missing_dataset(tmp_path):
    out = tmp_path / "beh"
    _assert_one_line_error(*_cli(["offline", "--dataset", tmp_path / "nowhere", "--out", out,
                                  *OFFLINE, "--json"]))
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_cli_offline_pool_smaller_than_behaviors(cli_runs, tmp_path):
    _step(cli_runs, "collect")
    out = tmp_path / "beh"
    rc, stdout, err = _cli(["offline", "--dataset", cli_runs["paths"]["ds"], "--out", out,
                            "--pool-size", "1", "--behaviors", "3", "--json"])
    _assert_one_line_error(rc, stdout, err)
    assert "pool" in err
    assert not out.exists()


def test_cli_collect_into_non_empty_folder(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    _assert_one_line_error(*_cli(["collect", *GRID, *COLLECT, "--out", out, "--json"]))
    assert [p.name for p in out.iterdir()] == ["precious.txt"]
    assert (out / "precious.txt").read_text() == "keep me"


def test_cli_behaviors_plot_and_export_reject_missing_inputs(tmp_path):
    _assert_one_line_error(*_cli(["behaviors", "plot", tmp_path / "nowhere", "--json"]))
    _assert_one_line_error(*_cli(["export", "minari", "--dataset", tmp_path / "nowhere",
                                  "--out", tmp_path / "r", "--json"]))
    assert not (tmp_path / "r").exists()
