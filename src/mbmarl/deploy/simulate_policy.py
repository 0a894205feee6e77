"""``mbmarl deploy simulate`` for a searcher with memory (a policy bundle: ``recurrent`` or
``belief-input``): the bundle loaded and recognized, the world it flies in (its own, or any
plume field of the same sizes), and missions flown by the numpy or ONNX runtime on the compiled
evaluation's keys, the lossy link played as :mod:`mbmarl.deploy.simulate` plays it for MBMARL's
bundles (its :func:`~mbmarl.deploy.simulate.fly_team`, with a :class:`PolicyTeam`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mbmarl.core.comm import check_loss
from mbmarl.deploy.memory_runtime import check_step
from mbmarl.deploy.runtime import BundleError, check_actions
from mbmarl.deploy.simulate import (
    Missions,
    Team,
    _count,
    bundle_spec,
    check_flight,
    fly_team,
)
from mbmarl.support.errors import InputError


def load_policy_bundle(path):
    from mbmarl.deploy.policy_bundle import PolicyBundle

    try:
        return PolicyBundle.load(path)
    except BundleError as exc:
        raise InputError(str(exc)) from None


def bundle_format(path) -> str | None:
    """The ``format`` bundle.json names (``None`` where there is none to read): which loader.
    Read as the loaders read it (a plain file inside the folder, its size bounded)."""
    from mbmarl.deploy.bundle_files import member_path, read_meta

    meta_path = Path(path) / "bundle.json"
    try:
        member_path(path, "bundle.json")
        if not meta_path.is_file():
            return None
        meta = read_meta(meta_path)
    except BundleError:
        return None
    return meta.get("format") if isinstance(meta, dict) else None


def policy_env(pb, field=None):
    """``(env, bundle)``: the bundle's own environment, or the plume ``field`` (any field of
    the same sizes: a searcher with memory is meant for plumes it was not trained on), and the
    bundle as it flies there. In another world a belief-input bundle's belief is rebuilt for
    that world's box, step and detection range from the bundle's ``belief_config``, as the
    compiled evaluation builds it there (``pb`` itself is left as it was loaded)."""
    from mbmarl.envs.registry import env_spec, make_env

    spec = bundle_spec(pb)
    if field is not None:
        spec = env_spec("plume", str(field), spec.agents, spec.max_steps, wall=spec.wall)
    env = make_env(spec)
    if (env.num_agents, env.obs_dim, env.num_actions) != (pb.num_agents, pb.obs_dim,
                                                         pb.num_actions):
        raise InputError(f"{pb.root}: the bundle's agents, observations or actions do not "
                          f"fit {spec.field or spec.env}")
    if field is not None and pb.planner is not None:
        from mbmarl.deploy.planner_export import planner_from_meta

        pb = pb.with_planner(planner_from_meta(pb, env))
    if field is not None and pb.belief is not None:
        from mbmarl.algos.belief_input import BeliefInputConfig, encoder_constants, feature_dim

        try:
            cfg = BeliefInputConfig(**pb.meta["belief_config"])
        except TypeError as exc:
            raise InputError(f"{pb.root}: belief_config is not belief-input's ({exc})") from None
        _check_belief_size(pb, env, cfg)
        belief = encoder_constants(env, cfg)
        if feature_dim(belief) != int(pb.meta["feature_dim"]):
            raise InputError(f"{pb.root}: its belief_config gives other features than its "
                              "policy reads")
        pb = pb.with_belief(belief)
    return env, pb


def _check_belief_size(pb, env, cfg) -> None:
    """Refuse, before the encoder lays out its cells, a belief_config that would give a belief
    beyond the limit in this box (a spacing of 1e-6 m: exabytes)."""
    from mbmarl.algos.belief_input import box_extent
    from mbmarl.deploy.policy_bundle import MAX_BELIEF

    cfg.validate()
    # at most the encoder's count (round(e / s) + 1 a side): no bundle at the limit is refused
    # here, and above the bound the encoder's own exact check allocates a few times the limit
    cells = math.prod(max(1.0, float(e) / cfg.belief_spacing + 0.5) for e in box_extent(env))
    if cfg.hypotheses * cells > MAX_BELIEF:
        raise InputError(f"{pb.root}: its belief_config gives a belief of {cfg.hypotheses:,} "
                          f"hypotheses x {cells:,.0f} cells or more in this box (limit "
                          f"{MAX_BELIEF:,})")


def _gru_backend(pb, backend: str):
    """``step(h, x, prev) -> (h', actions)`` over a batch: numpy, or the bundle's ONNX model."""
    from mbmarl.deploy.memory_runtime import gru_step

    if backend == "numpy":
        where = f"{pb.root / 'weights.npz'}: policy"

        def step(h, x, prev):
            with np.errstate(all="ignore"):  # overflow is refused just below, not printed
                h, logits = gru_step(pb.params, h, x, prev)
            check_step(h, logits, where)
            return h, logits.argmax(-1).astype(np.int64)
        return step
    if backend != "onnxruntime":
        raise InputError(f"unknown backend {backend!r} (numpy or onnxruntime)")
    from mbmarl.deploy.onnx_graphs import Session

    name = pb.meta["model"]
    where = f"{pb.root}: {name}"
    sess = Session(pb.read(name), where)

    def step(h, x, prev):
        a, h2, logits = sess.run(["action", "h_next", "logits"],
                                 {"obs": np.asarray(x, np.float32), "prev_action": prev, "h": h})
        if a.shape != prev.shape or h2.shape != h.shape or logits.shape != (len(prev),
                                                                           pb.num_actions):
            raise BundleError(f"{where}: outputs of shapes {a.shape}, {h2.shape}, "
                              f"{logits.shape}; not the GRU step the bundle describes")
        check_step(h2, logits, where)
        return h2, check_actions(a, pb.num_actions, where)
    return step


def policy_bytes(pb, agents: int) -> float:
    """What ``agents`` agents of a policy bundle hold over the missions flown at once: the
    GRU's state, inputs and gates, and (belief-input) each one's encoder: its belief and its
    copy of the cells, and the temporaries of one update (a few beliefs, one at a time)."""
    f, hid = int(pb.meta["feature_dim"]), int(pb.meta["hidden"])
    per = 4.0 * (2 * f + 10 * hid)
    once = 0.0
    if pb.belief is not None:
        k, c = pb.belief["log_q"].shape[0], pb.belief["cells"].shape[1]
        per += 4.0 * (k * c + 3 * c + 6 * k) + 4096  # + the object and its set of places
        once = 4.0 * 8 * k * c
    return agents * per + once


class PolicyTeam(Team):
    """A policy bundle's agents over the missions at once: one GRU step for every agent of
    every mission (a batch), each agent's belief encoder (belief-input) fed what arrived."""

    link = "act"

    def __init__(self, pb, step_gru, missions: int, n: int):
        from mbmarl.deploy.belief_runtime import BeliefEncoder

        hid = int(pb.meta["hidden"])
        self.step_gru, self.n = step_gru, n
        self.encoders = ([[BeliefEncoder(pb.belief) for _ in range(n)] for _ in range(missions)]
                         if pb.belief is not None else None)
        self.h = np.zeros((missions * n, hid), np.float32)
        self.feature_dim = int(pb.meta["feature_dim"])
        self.prev = np.full(missions * n, pb.num_actions, np.int64)

    def start(self, o, arrived):
        if self.encoders is not None:
            for row in self.encoders:
                for enc in row:
                    enc.start()
        return self.step(o, arrived)

    def step(self, o, arrived):
        missions, n = o.shape[:2]
        x = o.reshape(missions * n, -1)
        if self.encoders is not None:
            feats = np.zeros((missions * n, self.feature_dim), np.float32)
            searching = np.ones((missions, n), bool) if self.searching is None \
                else self.searching
            for m in range(missions):
                for i, enc in enumerate(self.encoders[m]):
                    if not searching[m, i]:
                        continue  # done: it stays where it is, and nothing reads its belief
                    enc.update([(j, o[m, j]) for j in range(n) if arrived[m, i, j]], o[m, i, :3])
                    feats[m * n + i] = enc.features(o[m, i, :3], o[m, i, 3])
            x = feats
        self.h, self.prev = self.step_gru(self.h, x, self.prev)
        return self.prev.reshape(missions, n)

    def shown(self, t: int, arrived):
        # the arrivals this decision fused (the encoder's; the GRU alone has none)
        return arrived, ({} if self.encoders is None
                         else {"belief": belief_mass(self.encoders[0][0])})


def fly_policy(pb, env, missions: int, comm_loss: float, seed: int = 0,
               backend: str = "numpy", record: bool = False, progress=None) -> Missions:
    """``missions`` missions of a policy bundle's agents, on the compiled evaluation's keys:
    greedy, a simulated mission is the compiled controller's episode at any p. ``record``: the
    first mission kept for a replay (the link, and a belief-input bundle's first agent's
    belief)."""
    check_loss(comm_loss)
    missions = _count(missions)
    if pb.planner is not None or pb.actor is not None:
        from mbmarl.deploy.simulate_planner import fly_planner

        return fly_planner(pb, env, missions, comm_loss, seed, backend, record, progress)
    n, horizon, hid = env.num_agents, int(env.max_steps), int(pb.meta["hidden"])
    check_flight(missions, n, horizon, pb.obs_dim, hid, policy_bytes(pb, missions * n))
    team = PolicyTeam(pb, _gru_backend(pb, backend), missions, n)
    m = fly_team(team, env, missions, comm_loss, seed, record, progress)
    m.actions = []  # the GRU's actions are in the replay; none is kept per step
    if m.replay is not None and team.encoders is not None:
        m.replay["cells"] = team.encoders[0][0].cells  # [3, C]: where the belief panel lies
    return m


def belief_mass(enc) -> np.ndarray:
    """``[C]``: an encoder's belief over its source cells (summed over hypotheses)."""
    w = np.exp(enc.logb.astype(np.float64) - enc.logb.max())
    m = w.sum(0)
    return m / m.sum()
