"""A recorded episode as an animation: :mod:`mbmarl.reporting.frames` step by step, beside
the searcher's belief over the source where the controller shows one (infotaxis: the first
agent's, summed over depth), with a caption of the step and who has found the source.

GIF needs Pillow (the core has it); MP4 needs moviepy (the ``video`` extra).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from mbmarl.reporting.frames import Frames, colour
from mbmarl.support.errors import InputError

WRITERS = {".gif": "Pillow", ".mp4": "moviepy"}
MAX_FRAMES = 400  # a longer episode is shown every k-th step
FPS = 12
CAPTION = 18  # pixels of the caption strip


def check_video_path(path) -> Path:
    """A video path whose writer is installed and that can be written (an existing file is
    replaced), or one line: before any work."""
    from mbmarl.artifacts.folders import check_file_out

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in WRITERS:
        raise InputError(f"a video must end in {' or '.join(WRITERS)}, got {p.name!r}")
    module = {"Pillow": "PIL", "moviepy": "moviepy"}[WRITERS[suffix]]
    if importlib.util.find_spec(module) is None:
        raise InputError(f"writing {suffix} needs {WRITERS[suffix]}: pip install "
                          f"'mbmarl[video]', or write a .gif")
    check_file_out(p, overwrite=True)
    return p


def grid_counts(cells) -> list[int]:
    """Cells along x, y, z of a belief's regular grid ``cells [3, C]`` (x slowest)."""
    return [len(np.unique(np.round(c, 9))) for c in np.asarray(cells)]


def belief_panel(view, counts, shape_xy) -> np.ndarray:
    """``[y, x, 3]`` of a belief ``view [C]`` over a grid of ``counts`` cells: summed over
    depth, scaled to its own maximum, drawn at ``shape_xy`` pixels, y upwards as the map."""
    b = np.asarray(view, np.float64).reshape(counts).sum(2)  # [nx, ny]
    b = b / max(b.max(), 1e-300)
    ix = np.minimum(np.arange(shape_xy[0]) * counts[0] // shape_xy[0], counts[0] - 1)
    iy = np.minimum(np.arange(shape_xy[1]) * counts[1] // shape_xy[1], counts[1] - 1)
    small = colour(np.sqrt(b))  # [nx, ny, 3]; sqrt: a faint second mode stays visible
    return small[ix[None, :], iy[::-1][:, None]]  # [rows: y from the top, columns: x]


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    strip = Image.new("RGB", (img.shape[1], CAPTION), (0, 0, 0))
    ImageDraw.Draw(strip).text((4, 3), text, fill=(235, 235, 235))
    return np.concatenate([np.asarray(strip), img], 0)


def replay_frames(env, trajectory, steps, success, views=None, cells=None, size: int = 320,
                  title: str = "") -> list[np.ndarray]:
    """Frames of one episode: ``trajectory [T + 1, n, obs_dim]`` (the observations from the
    reset on), each agent's ``steps [n]`` and ``success [n]``. ``views``, what the controller
    showed after each step, any of: ``belief [T, C]`` over ``cells`` (drawn beside the map),
    ``behavior [T, n]`` (each agent's, in the caption), ``received [T, n, n]`` (the link:
    which messages the step delivered, receiver by sender; drawn between the agents, the lost
    ones counted in the caption)."""
    traj = np.asarray(trajectory)
    steps, success = np.asarray(steps).reshape(-1), np.asarray(success).reshape(-1)
    last = int(min(len(traj) - 1, steps.max()))
    stride = max(1, -(-(last + 1) // MAX_FRAMES))
    fr = Frames(env, size)
    fr.start(traj[0, :, :-1])
    views = {k: np.asarray(v) for k, v in (views or {}).items()}
    belief, behaviors, link = (views.get(k) for k in ("belief", "behavior", "received"))
    counts = None if belief is None else grid_counts(cells)
    n = traj.shape[1]
    out = []
    for t in range(0, last + 1):
        fr.move(traj[t, :, :-1])  # every step moves the trails; only every stride-th is shown
        if t % stride and t != last:
            continue
        found = success & (steps <= t)
        shown = max(t - 1, 0)  # the view after step t - 1 is what the controller acted on at t
        img = fr.image(found, steps > t, None if link is None or t == 0 else link[shown])
        if belief is not None:
            panel = belief_panel(belief[shown], counts, fr.shape)
            img = np.concatenate([img, np.full((img.shape[0], 4, 3), 255, np.uint8), panel], 1)
        who = ", ".join(f"agent {i}" for i in np.flatnonzero(found))
        text = f"{title}  step {t}/{last}"
        if behaviors is not None:
            text += "  behaviors " + " ".join(map(str, behaviors[shown]))
        if link is not None and n > 1 and t > 0:
            lost = int((~link[shown].astype(bool)).sum())  # an agent's own state never is
            text += f"  link {lost}/{n * (n - 1)} lost"
        text += f"  found by {who}" if who else ""
        out.append(_caption(img, text.strip()))
    return out


def write_video(frames: list[np.ndarray], path, fps: int = FPS) -> Path:
    """``frames`` to ``path`` (.gif or .mp4, :func:`check_video_path`; an existing video is
    replaced), the last frame held for a second; written whole, then moved into place."""
    from mbmarl.artifacts.folders import atomic_file

    p = check_video_path(path)
    frames = list(frames)
    with atomic_file(p, overwrite=True) as tmp:
        if p.suffix.lower() == ".gif":
            from PIL import Image

            # one palette for every frame (adaptive per frame costs ~80 ms each)
            pal = Image.fromarray(np.concatenate(frames[:: max(1, len(frames) // 8)], 0)
                                  ).quantize(255, dither=Image.Dither.NONE)
            imgs = [Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE)
                    for f in frames]
            durations = [int(1000 / fps)] * (len(imgs) - 1) + [1000]
            imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:],
                         duration=durations, loop=0)
        else:
            from moviepy import ImageSequenceClip

            even = [f[: f.shape[0] // 2 * 2, : f.shape[1] // 2 * 2]  # yuv420: even sides
                    for f in frames + [frames[-1]] * fps]
            ImageSequenceClip(even, fps=fps).write_videofile(str(tmp), logger=None, audio=False)
    return p
