"""Frames of a search (issue 38): every adapter renders ``rgb_array`` frames of every world,
a frame follows the agents, Gymnasium's RecordVideo records an episode, and SB3's
make_vec_env works with its defaults (it asks for ``render_mode="rgb_array"``)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import mbmarl.adapters.gymnasium  # noqa: F401 (registers the ids)
from mbmarl import InputError
from mbmarl.adapters.pettingzoo import parallel_env
from mbmarl.algos.registry import GRADIENT
from mbmarl.reporting.frames import Frames


@pytest.mark.parametrize("env_id", ["mbmarl/Plume-v0", "mbmarl/Grid-v0", "mbmarl/TwoRegion-v0"])
def test_every_world_renders_frames_that_follow_the_agent(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array", max_steps=50)
    env.reset(seed=3)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert max(first.shape[:2]) == 320 and min(first.shape[:2]) >= 8
    for _ in range(4):
        env.step(0)  # the first move: +x on every world
    moved = env.render()
    assert moved.shape == first.shape
    assert (moved != first).any(axis=2).sum() > 4  # the agent's square moved and left a trail


def test_a_frame_draws_the_agent_where_it_is_and_rings_the_source_once_found():
    from mbmarl.envs.grid import GridEnv
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.fields import default_field

    g = GridEnv(1)
    fr = Frames(g, size=300)  # 30 cells: 10 pixels each
    img = fr.draw(np.array([[5.0, 7.0]]))
    assert (img[75, 55] == fr_colour(0)).all()  # row y = 7, column x = 5 (cell centres)
    env = PlumeEnv(default_field(), 2)
    fr = Frames(env)
    p = env.default_params()
    at = np.asarray(p.points[:2])
    before = fr.draw(at, found=np.array([False, False]))
    after = fr.image(found=np.array([True, False]))
    ringed = (after == 255).all(axis=2) & ~(before == 255).all(axis=2)
    ys, xs = np.nonzero(ringed)
    cx, cy = fr._pixels(np.asarray(p.target)[None])[0]
    assert len(xs) > 8 and abs(xs.mean() - cx) < 2 and abs(ys.mean() - cy) < 2


def fr_colour(i):
    from mbmarl.reporting.frames import AGENT_COLOURS

    return AGENT_COLOURS[i]


def test_pettingzoo_and_the_vector_env_render_one_frame_per_world_and_copy():
    p = parallel_env("grid", agents=3, max_steps=20, render_mode="rgb_array")
    p.reset(seed=0)
    p.step({a: 0 for a in p.agents})
    assert p.render().shape == (320, 320, 3)
    assert parallel_env("grid", agents=2, max_steps=20).render() is None  # no mode: no frame
    v = gymnasium.make_vec("mbmarl/Grid-v0", num_envs=3, vectorization_mode="vector_entry_point",
                           render_mode="rgb_array", max_steps=20)
    v.reset(seed=0)
    v.step(np.zeros(3, int))
    frames = v.render()
    assert len(frames) == 3 and all(f.shape == (320, 320, 3) for f in frames)
    with pytest.raises(InputError, match=r"render\(\) before reset\(\)"):
        gymnasium.make("mbmarl/Grid-v0", render_mode="rgb_array").unwrapped.render()


def test_record_video_writes_an_episode(tmp_path):
    pytest.importorskip("moviepy")  # the video extra (make test installs it)
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make("mbmarl/Grid-v0", render_mode="rgb_array", max_steps=30),
                      str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(0)
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_sb3_make_vec_env_works_with_its_defaults():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("mbmarl/Grid-v0", n_envs=2, env_kwargs={"max_steps": 20})
    venv.reset()
    assert venv.render_mode == "rgb_array"
    assert venv.get_images()[0].shape == (320, 320, 3)
    venv.close()


def test_a_replay_shows_each_step_and_says_who_found_the_source(tmp_path):
    from PIL import Image

    from mbmarl.envs.grid import GridEnv
    from mbmarl.reporting.replay import replay_frames, write_video

    env = GridEnv(2)
    traj = np.array([[[1, 1, 0.1], [3, 1, 0.1]], [[2, 1, 0.1], [3, 2, 0.1]],
                     [[3, 1, 0.1], [3, 3, 0.1]]], np.float32)  # [T + 1, n, (x, y, v)]
    frames = replay_frames(env, traj, steps=[2, 2], success=[True, False])
    assert len(frames) == 3
    assert all(f.shape == frames[0].shape and f.dtype == np.uint8 for f in frames)
    assert (frames[1] != frames[0]).any() and (frames[2] != frames[1]).any()
    out = write_video(frames, tmp_path / "a" / "replay.gif")
    with Image.open(out) as gif:
        assert gif.n_frames == 3 and gif.size == frames[0].shape[1::-1]
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["replay.gif"]  # no temporary left


def test_a_replay_draws_the_link_and_counts_the_lost_messages(monkeypatch):
    from mbmarl.envs.grid import GridEnv
    from mbmarl.reporting import replay
    from mbmarl.reporting.frames import LINK

    env = GridEnv(3)
    traj = np.array([[[1, 1, 0.1], [5, 1, 0.1], [1, 5, 0.1]]] * 3, np.float32)
    every = np.ones((2, 3, 3), bool)
    cut = every.copy()
    cut[:, 0, 1] = cut[:, 1, 0] = False  # agents 0 and 1 hear nothing of each other
    captions = []
    monkeypatch.setattr(replay, "_caption", lambda img, text: captions.append(text) or img)
    full = replay.replay_frames(env, traj, [2] * 3, [False] * 3, {"received": every})
    lost = replay.replay_frames(env, traj, [2] * 3, [False] * 3, {"received": cut})
    assert "link 0/6 lost" in captions[1] and "link 2/6 lost" in captions[4]
    assert "lost" not in captions[0]  # the reset: no step, no message yet
    line = lambda f: (f == LINK).all(axis=2)  # noqa: E731
    assert line(full[1]).sum() > line(lost[1]).sum() > 0  # one line fewer, the others stay


def test_the_belief_panel_puts_the_belief_where_its_cell_is():
    from mbmarl.reporting.frames import colour
    from mbmarl.reporting.replay import belief_panel

    counts = [4, 2, 3]  # x, y, z cells; x slowest as the belief's grid is laid out
    view = np.zeros(counts)
    view[3, 1, :] = 1.0  # the far corner in x, the upper cell in y, every depth
    img = belief_panel(view.ravel(), counts, (40, 20))
    bright = (img == colour(np.array(1.0))).all(axis=2)
    ys, xs = np.nonzero(bright)
    assert img.shape == (20, 40, 3)
    assert xs.min() >= 30 and ys.max() < 10  # x in its last quarter, y in the top half (up)


def test_a_video_path_is_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import importlib.util

    from hostile import refused

    base = ["baseline", GRADIENT, "--trials", "1", "--max-steps", "5"]
    refused([*base, "--video", str(tmp_path / "x.avi")], tmp_path, capsys, "must end in .gif")
    (tmp_path / "d.gif").mkdir()
    refused([*base, "--video", str(tmp_path / "d.gif")], tmp_path, capsys, "is a folder")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "moviepy" else real(name, *a))
    refused([*base, "--video", str(tmp_path / "x.mp4")], tmp_path, capsys,
            "needs moviepy", "mbmarl[video]")


def test_a_family_of_fields_renders_the_episodes_own_field(small_family):
    p = parallel_env("plume-family", field=str(small_family), agents=2, max_steps=20,
                     render_mode="rgb_array")
    seen = {}
    for seed in range(8):  # each reset draws one of the family's 2 train fields
        p.reset(seed=seed)
        seen.setdefault(p._s.frames.field_index, p.render())
    assert set(seen) == {0, 1}
    a, b = seen[0], seen[1]
    assert a.shape == b.shape and (a != b).any(axis=2).mean() > 0.05  # two plumes, not one
