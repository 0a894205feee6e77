"""Online-training metrics as TensorBoard event files (``mbmarl run --tensorboard DIR``).

One run directory per (algorithm, seed): ``DIR/<run name>/<algorithm>/seed<s>``, so
``tensorboard --logdir DIR`` lists every run, algorithm and seed. The global step is the
online episode index (0-based, the ``episode`` of ``metrics/online.jsonl``). Tags, one value
per episode unless said, each named for what it holds:

- ``charts/reward_per_agent_step``: the episode's average reward per agent per step (the
  paper's y-axis, ``avg_reward`` in ``metrics/online.jsonl``; not a return);
- ``charts/episode_length``: steps until every agent was done (or the step limit);
- ``charts/success_any``: 1 when any agent found the source, else 0;
- ``charts/epsilon``: the behavior selector's exploration rate at the episode's end;
- ``losses/...``, what each learner optimizes, as the mean over its agents:
  the behavior selector's ``td_loss`` and ``q_values`` (mean Q of the taken behavior) and
  MAAC's ``critic_loss``, ``actor_loss`` and ``q_values``, each of the current networks on
  one replay minibatch per agent drawn at the episode's end (no update is made from it;
  nothing is written while the buffers hold less than a minibatch); REINFORCE's
  ``policy_loss``, ``value_loss`` and ``entropy`` of the episode's own update;
- ``charts/SPS``: agent-steps per second of one compiled call (a chunk of episodes for a
  learner, all episodes for an algorithm that does not learn online), counted like
  ``mbmarl bench online``: seeds x agents x max_steps x episodes of the call over its wall time
  (all seeds run together, so every seed shows the same value; the first call includes
  compilation). Written at the call's last episode.

A resumed run (``--resume``) first reads the event files already in each directory and writes
only (tag, step) pairs not there yet: the episodes a killed run wrote are not repeated, and the
episodes it trained but had not written yet (they are in the checkpoint) are filled in.

``tensorboardX`` is imported only when a sink is made.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
import struct
from pathlib import Path

import numpy as np

from mbmarl.artifacts.folders import check_writable, safe_name
from mbmarl.core.metrics import METRIC_KEYS
from mbmarl.support.errors import InputError

OFFLINE = "offline"  # the run directory of the offline phase's curves, beside the algorithms'
TAGS = {"avg_reward": "charts/reward_per_agent_step", "episode_length": "charts/episode_length",
        "success_any": "charts/success_any"}  # fmt: skip
LOSSES = ("td_loss", "q_values", "policy_loss", "value_loss", "entropy", "critic_loss",
          "actor_loss")
_FILES = itertools.count()  # event file names unique within a process (their clock is seconds)


def check_dir(root, name: str) -> Path:
    """Fail before any work unless ``root/name`` is or can be made a writable folder and
    tensorboardX is there; returns ``root/name``."""
    if importlib.util.find_spec("tensorboardX") is None:
        raise InputError("--tensorboard needs tensorboardX (pip install 'mbmarl[tensorboard]')")
    safe_name(name, "run name")
    out = Path(root) / name
    try:
        check_writable(out / "events")
    except InputError as exc:
        raise InputError(f"--tensorboard {root}: {exc}") from None
    return out


def read_scalars(folder) -> dict:
    """``{tag: [(step, value), ...]}`` of the scalar summaries in the event files of ``folder``
    (file by file in name order; a record cut off by a killed writer ends its file)."""
    from tensorboardX.proto import event_pb2

    out: dict = {}
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos + 12 <= len(data):
            (n,) = struct.unpack("<Q", data[pos : pos + 8])
            end = pos + 12 + n + 4
            if end > len(data):
                break
            event = event_pb2.Event()
            try:
                event.ParseFromString(data[pos + 12 : pos + 12 + n])
            except Exception:  # a damaged record: what came before stands
                break
            for v in event.summary.value:
                if v.WhichOneof("value") == "simple_value":
                    out.setdefault(v.tag, []).append((int(event.step), float(v.simple_value)))
            pos = end
    return out


class TensorBoardSink:
    """Writes per-episode metrics ``[K seeds, C episodes, ...]`` to ``root/<algo>/seed<s>``.

    No (tag, step) is written twice by one sink; with ``resume``, nor one already in those
    directories' event files."""

    def __init__(self, root, seeds, agents: int, max_steps: int, resume: bool = False):
        from tensorboardX import SummaryWriter

        self._writer_cls = SummaryWriter
        self.root = Path(root)
        self.seeds = list(seeds)
        self.steps_per_episode = len(self.seeds) * int(agents) * int(max_steps)
        self.resume = resume
        self._writers: dict = {}
        self._written: dict = {}  # (algo, seed) -> {tag: last step already on disk}

    def folder(self, algo: str, seed: int) -> Path:
        return self.root / algo / f"seed{int(seed)}"

    def _writer(self, algo: str, seed: int):
        key = (algo, seed)
        if key not in self._writers:
            folder = self.folder(algo, seed)
            before = read_scalars(folder) if self.resume and folder.is_dir() else {}
            self._written[key] = {t: max(s for s, _ in rows) for t, rows in before.items()}
            suffix = f".{next(_FILES):06d}.{os.getpid()}"  # in name order within a second
            self._writers[key] = self._writer_cls(str(folder), filename_suffix=suffix)
        return self._writers[key], self._written[key]

    def write(self, algo: str, out: dict, first: int, seconds: float | None = None) -> None:
        """Episodes ``first .. first + C - 1`` of every seed; with ``seconds``, the wall time of
        the call that computed them, for ``charts/SPS``."""
        out = {k: np.asarray(v) for k, v in out.items()}
        episodes = out["avg_reward"].shape[1]
        tags = {k: TAGS[k] for k in TAGS if k in out}
        tags.update({k: f"losses/{k}" if k in LOSSES else f"charts/{k}"
                     for k, v in out.items() if k not in METRIC_KEYS and v.ndim == 2})
        sps = None
        if seconds is not None and seconds > 0:
            sps = self.steps_per_episode * episodes / seconds
        for i, seed in enumerate(self.seeds):
            writer, written = self._writer(algo, seed)

            def add(tag, value, step, writer=writer, written=written):
                if step > written.get(tag, -1) and np.isfinite(value):
                    writer.add_scalar(tag, float(value), step)
                    written[tag] = step

            for c in range(episodes):
                for key, name in tags.items():
                    add(name, out[key][i, c], first + c)
            if sps is not None:
                add("charts/SPS", sps, first + episodes - 1)
            writer.flush()

    def write_offline(self, histories) -> None:
        """The offline phase's training curves, one history per seed (the behavior set's
        ``info["training"]``: ``[{"epoch": e, metric: value, ...}, ...]``), as
        ``offline/<metric>`` at step ``epoch`` under ``offline/seed<s>``; on a resume only
        the epochs the event files lack."""
        for seed, history in zip(self.seeds, histories, strict=True):
            writer, written = self._writer(OFFLINE, seed)
            for row in history:
                step = int(row["epoch"])
                for key, value in row.items():
                    tag, v = f"offline/{key}", np.asarray(value)
                    number = v.ndim == 0 and v.dtype.kind in "iuf"
                    if (key != "epoch" and number and step > written.get(tag, -1)
                            and np.isfinite(v)):
                        writer.add_scalar(tag, float(v), step)
                        written[tag] = step
            writer.flush()

    def close(self) -> None:
        for w in self._writers.values():
            w.close()
        self._writers.clear()
