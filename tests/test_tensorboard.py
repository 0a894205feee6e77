"""``mbmarl run --tensorboard DIR``: event files per (algorithm, seed), read back and compared
with the run's own metrics; a bad DIR fails before any work; a resumed run writes no episode
twice and leaves none out."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.registry import RANDOM, REINFORCE, Algorithm
from mbmarl.core import loop
from mbmarl.reporting.tensorboard import TensorBoardSink

TINY = [  # an online learner and a searcher that does not learn: no collection, no offline phase
    "run", "--env", "grid", "--agents", "2", "--max-steps", "15", "--seeds", "2", "--seed", "3",
    "--online-episodes", "4", "--eval-trials", "2", "--set", "chunk=2",
    "--set", "reinforce.hidden=8", "--set", "algorithms=[reinforce, random]",
    "--set", "eval_epsilon=0",  # greedy only: the evaluation protocol is tested in test_run
]  # fmt: skip
ALGOS = (RANDOM, REINFORCE)


def read_events(folder) -> dict:
    """``{tag: [(step, value), ...]}`` of a run directory, read independently of the module
    under test: TensorBoard's own loader when it is installed, else the TFRecord framing
    (with its CRCs checked) and the Event protocol buffer of tensorboardX."""
    try:
        from tensorboard.backend.event_processing import event_accumulator
    except ImportError:
        event_accumulator = None
    if event_accumulator is not None:
        acc = event_accumulator.EventAccumulator(str(folder))
        acc.Reload()
        return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}
    from tensorboardX.proto import event_pb2
    from tensorboardX.record_writer import masked_crc32c

    out: dict = {}
    files = sorted(Path(folder).glob("events.out.tfevents.*"))
    assert files, f"no event file in {folder}"
    for path in files:
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            header = data[pos : pos + 8]
            (n,) = struct.unpack("<Q", header)
            assert struct.unpack("<I", data[pos + 8 : pos + 12])[0] == masked_crc32c(header)
            body = data[pos + 12 : pos + 12 + n]
            assert struct.unpack("<I", data[pos + 12 + n : pos + 16 + n])[0] == masked_crc32c(body)
            event = event_pb2.Event.FromString(body)
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
            pos += 16 + n
    return out


@pytest.fixture(scope="module")
def tb_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("tb")
    rc = cli.main([*TINY, "--runs-dir", str(root / "runs"), "--name", "t",
                   "--tensorboard", str(root / "board"), "--json"])  # fmt: skip
    assert rc == 0
    return root / "runs" / "t", root / "board" / "t"


def test_one_directory_per_algorithm_and_seed(tb_run):
    _, board = tb_run
    dirs = sorted(p.relative_to(board).as_posix() for p in board.glob("*/*") if p.is_dir())
    assert dirs == [f"{a}/seed{s}" for a in ALGOS for s in (3, 4)]


def test_scalars_are_the_runs_own_metrics_per_episode(tb_run):
    run_dir, board = tb_run
    rows = [json.loads(x) for x in (run_dir / "metrics/online.jsonl").read_text().splitlines()]
    for algo in ALGOS:
        for seed in (3, 4):
            ev = read_events(board / algo / f"seed{seed}")
            mine = sorted(
                (r for r in rows if r["algo"] == algo and r["seed"] == seed),
                key=lambda r: r["episode"],
            )
            assert len(mine) == 4
            for tag, key in (
                ("charts/reward_per_agent_step", "avg_reward"),
                ("charts/success_any", "success_any"),
                ("charts/episode_length", "episode_length"),
            ):
                assert [s for s, _ in ev[tag]] == [r["episode"] for r in mine], (algo, tag)
                want = np.float32([float(r[key]) for r in mine])
                np.testing.assert_array_equal(np.float32([v for _, v in ev[tag]]), want)
            sps = ev["charts/SPS"]
            # the learner: one value per compiled chunk of 2 episodes; the searcher: one call
            assert [s for s, _ in sps] == ([3] if algo == RANDOM else [1, 3])
            assert all(v > 0 for _, v in sps)
            # a controller's episodes (not a learner's) also count its revisits; a learner
            # shows the terms it optimizes
            losses = {f"losses/{k}" for k in ("policy_loss", "value_loss", "entropy")}
            extra = {"charts/revisit_fraction"} if algo == RANDOM else losses
            if algo == REINFORCE:
                steps = [[s for s, _ in ev[t]] for t in sorted(losses)]
                assert steps == [[0, 1, 2, 3]] * 3
                assert all(v >= 0 for _, v in ev["losses/value_loss"])
                # a policy over the grid's 4 moves: 0 < entropy <= log 4
                assert all(0 < v <= np.log(4) + 1e-6 for _, v in ev["losses/entropy"])
            assert set(ev) == {"charts/reward_per_agent_step", "charts/success_any",
                               "charts/episode_length", "charts/SPS"} | extra  # fmt: skip


@pytest.mark.parametrize("bad", ["file", "file/below"])
def test_unwritable_dir_is_one_line_exit_2_before_any_work(bad, tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    runs = tmp_path / "runs"
    rc = cli.main([*TINY, "--runs-dir", str(runs), "--tensorboard", str(tmp_path / bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--tensorboard" in err[0] and "Traceback" not in err[0]
    assert not runs.exists()
    rc = cli.main(["run", "--resume", "x", "--runs-dir", str(runs),
                   "--tensorboard", str(tmp_path / bad)])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--tensorboard" in err[0]


def _metrics(episodes: int, first: int = 0) -> dict:
    """Fake per-episode metrics ``[2 seeds, episodes]`` whose values name their episode."""
    e = np.arange(first, first + episodes, dtype=np.float32)
    seeds = np.array([[0.0], [100.0]], np.float32)
    return {
        "avg_reward": seeds + e,
        "success_any": np.broadcast_to(e % 2 == 0, (2, episodes)),
        "success": np.zeros((2, episodes, 3), bool),  # per agent: not a chart
        "steps_to_find": np.full((2, episodes), -1),
        "episode_length": np.broadcast_to(e.astype(np.int32) + 5, (2, episodes)),
        "epsilon": seeds / 1000 + 0.5 - e / 100,
    }


@pytest.mark.parametrize(
    "written_before, sps_steps",  # SPS: 2 seeds x 3 agents x 10 steps x C episodes / seconds
    [(3, [(1, 240.0), (2, 120.0), (5, 480.0), (7, 480.0)]),
     (6, [(1, 240.0), (3, 240.0), (5, 240.0), (7, 480.0)])],
)  # fmt: skip
def test_resume_writes_each_episode_once(written_before, sps_steps, tmp_path):
    """A killed run wrote ``written_before`` episodes; its checkpoint holds 4 (so it wrote
    fewer than it trained, or more). The resumed run is handed the checkpoint's episodes,
    then trains 4..7: every episode ends up there exactly once, with its value."""
    sink = TensorBoardSink(tmp_path, [0, 1], agents=3, max_steps=10)
    for first in range(0, written_before, 2):
        c = min(2, written_before - first)
        sink.write("algo", _metrics(c, first), first, seconds=0.5)
    sink.close()
    for f in (tmp_path / "algo").glob("*/events.out.tfevents.*"):
        with open(f, "ab") as fh:  # a record cut off by the kill
            fh.write(struct.pack("<Q", 1000) + b"\0\0\0\0partial")

    again = TensorBoardSink(tmp_path, [0, 1], agents=3, max_steps=10, resume=True)
    again.write("algo", _metrics(4), 0)  # the checkpoint's episodes (no timing)
    for first in (4, 6):
        again.write("algo", _metrics(2, first), first, seconds=0.25)
    again.close()

    for i, seed in enumerate((0, 1)):
        folder = tmp_path / "algo" / f"seed{seed}"
        for f in folder.glob("events.out.tfevents.*"):  # drop the cut record for the reader
            data = f.read_bytes()
            if data.endswith(b"partial"):
                f.write_bytes(data[: -len(b"partial") - 12])
        ev = read_events(folder)
        full = _metrics(8)
        for tag, key in (("charts/reward_per_agent_step", "avg_reward"),
                         ("charts/epsilon", "epsilon"), ("charts/success_any", "success_any"),
                         ("charts/episode_length", "episode_length")):  # fmt: skip
            assert [s for s, _ in ev[tag]] == list(range(8)), tag
            np.testing.assert_array_equal(
                np.float32([v for _, v in ev[tag]]), np.float32(full[key][i])
            )
        assert "charts/success_rate" not in ev and "charts/steps_to_find" not in ev
        sps = ev["charts/SPS"]
        assert [s for s, _ in sps] == [s for s, _ in sps_steps]
        assert [v for _, v in sps] == pytest.approx([v for _, v in sps_steps])


# ---- the resume path of train_online, with a learner that compiles in no time -------------


def _fake_trainer(env, env_params, cfg):
    def init(key, inputs):
        return {"n": jnp.zeros((), jnp.int32), "w": jax.random.uniform(key)}

    def episode(carry, key, inputs):
        u = jax.random.uniform(key)
        metrics = {
            "avg_reward": carry["w"] + u,
            "success_any": u > 0.5,
            "success": jnp.stack([u > 0.5, u > 0.8]),
            "steps_to_find": jnp.int32(-1),
            "episode_length": (u * 15).astype(jnp.int32),
            "epsilon": 0.9 - 0.1 * carry["n"],
        }
        return {"n": carry["n"] + 1, "w": 0.9 * carry["w"] + 0.1 * u}, metrics

    return init, loop.episode_chunks(episode)


FAKE = Algorithm("fake", "a learner for the test", controller=None,
                 make_trainer=_fake_trainer, params=lambda carry: carry)  # fmt: skip


class Killed(Exception):
    pass


@pytest.mark.parametrize(
    "every, where",  # killed right after the checkpoint at 4 (episodes 0..2 written, 0..3
    [(2, "checkpoint"), (3, "progress")],  # saved) or after writing 0..4, checkpoint at 3
)
def test_train_online_resumed_after_a_kill_writes_each_episode_once(every, where, tmp_path,
                                                                    monkeypatch):  # fmt: skip
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline import RunConfig, RunFolder, phases

    cfg = RunConfig(env="grid", agents=2, max_steps=15, seeds=2, seed=3, online_episodes=6,
                    chunk=1, checkpoint_every=every, algorithms=(REINFORCE,))  # fmt: skip
    env, folder = make_env(cfg.env_spec()), RunFolder(tmp_path / "run")
    board = tmp_path / "board"
    real_save = phases.checkpoint.save

    def save(path, name, carries, parts, done):
        real_save(path, name, carries, parts, done)
        if where == "checkpoint" and done == 4:
            raise Killed

    def log(msg):
        if where == "progress" and "episode 5/" in msg:
            raise Killed

    monkeypatch.setattr(phases.checkpoint, "save", save)
    sink = TensorBoardSink(board, cfg.seed_list, cfg.agents, cfg.max_steps)
    with pytest.raises(Killed):
        phases.train_online(FAKE, env, cfg, {}, log, folder, sink)
    sink.close()
    written = len(read_events(board / "fake/seed3")["charts/reward_per_agent_step"])
    assert written == (3 if where == "checkpoint" else 5)

    sink = TensorBoardSink(board, cfg.seed_list, cfg.agents, cfg.max_steps, resume=True)
    _, metrics = phases.train_online(FAKE, env, cfg, {}, lambda m: None, folder, sink)
    sink.close()
    for i, seed in enumerate(cfg.seed_list):
        ev = read_events(board / f"fake/seed{seed}")
        assert set(ev) == {"charts/reward_per_agent_step", "charts/success_any",
                           "charts/episode_length", "charts/epsilon", "charts/SPS"}  # fmt: skip
        for tag, key in (("charts/reward_per_agent_step", "avg_reward"),
                         ("charts/epsilon", "epsilon"), ("charts/success_any", "success_any"),
                         ("charts/episode_length", "episode_length")):  # fmt: skip
            assert [s for s, _ in ev[tag]] == list(range(6)), tag
            np.testing.assert_array_equal(
                np.float32([v for _, v in ev[tag]]), np.float32(metrics[key][i])
            )
        # one SPS per chunk that was timed: the episodes of the checkpoint filled in have none
        timed = [0, 1, 2, 4, 5] if where == "checkpoint" else [0, 1, 2, 3, 4, 5]
        assert [s for s, _ in ev["charts/SPS"]] == timed


def test_the_offline_phase_curves_are_written_once_per_epoch(tmp_path):
    import numpy as np

    history = [{"epoch": e, "q_loss": 1.0 / e, "g_loss": np.float32(2.0 / e), "note": "x"}
               for e in (1, 2, 3)]
    sink = TensorBoardSink(tmp_path, [3, 4], agents=2, max_steps=15)
    sink.write_offline([history[:2], history])
    sink.close()
    again = TensorBoardSink(tmp_path, [3, 4], agents=2, max_steps=15, resume=True)
    again.write_offline([history, history])  # a resume: only seed 3's epoch 3 is new
    again.close()
    for seed in (3, 4):
        ev = read_events(tmp_path / "offline" / f"seed{seed}")
        assert set(ev) == {"offline/q_loss", "offline/g_loss"}
        assert [s for s, _ in sorted(ev["offline/q_loss"])] == [1, 2, 3]
        np.testing.assert_allclose([v for _, v in sorted(ev["offline/g_loss"])], [2, 1, 2 / 3],
                                   rtol=1e-6)
