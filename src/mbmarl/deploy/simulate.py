"""``mbmarl deploy simulate BUNDLE``: missions flown by the robot runtime against the environment.

Each agent runs :class:`mbmarl.deploy.runtime.Agent` (numpy, or the bundle's ONNX models through
onnxruntime); the environment is the library's JAX step, batched over missions. The simulator
plays the lossy link: after every step each directed message is lost with probability p
(:func:`mbmarl.core.comm.arrivals`), and what arrives is handed to the receiver's ``receive``.

Every key is the compiled evaluation's: mission m uses the m-th key of
``split(phase_key(seed, "evaluate"), missions)`` as :func:`mbmarl.core.rollout.rollout` does, its
steps the loop kit's :func:`mbmarl.core.loop.per_step_keys`, and the link at each step the draw
the compiled MBMARL controller makes (:func:`mbmarl.algos.selector.pick_keys` of that step's act
key). So with greedy selectors a simulated mission is the JAX controller's episode, step for
step, at any p; only the runtime's own exploration (``epsilon``, numpy's generator, seeded) is
drawn apart. A searcher with memory (a policy bundle) flies in
:mod:`mbmarl.deploy.simulate_policy`, on the same keys and link, through the same loop
(:func:`fly_team`: a :class:`Team` of agents is all a controller needs to be flown).
"""

from __future__ import annotations

import dataclasses
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

from mbmarl.algos.registry import BCQ
from mbmarl.algos.selector import pick_keys
from mbmarl.core import loop
from mbmarl.core.comm import arrivals, check_loss
from mbmarl.deploy.runtime import Agent, Bundle, BundleError, NumpyModels
from mbmarl.support.errors import InputError


def load_bundle(path) -> Bundle:
    try:
        return Bundle.load(path)
    except BundleError as exc:
        raise InputError(str(exc)) from None


class OrtModels:
    """The bundle's ONNX models in onnxruntime, with :class:`NumpyModels`' calls. Each model is
    read once, checked against its hash and against the graphs we export
    (:func:`mbmarl.deploy.onnx_graphs.check_model`), and handed to onnxruntime as bytes: what
    runs is what was verified. A call that runs too long is stopped (:class:`~mbmarl.deploy.
    onnx_graphs.Session`); Q values and selector values must be finite."""

    def __init__(self, bundle: Bundle):
        from mbmarl.deploy.onnx_graphs import Session

        self.root, self.models = bundle.root, bundle.meta["models"]
        d, n = bundle.obs_dim, bundle.num_agents

        def session(name, inputs, outputs):
            s = Session(bundle.read(name), f"{bundle.root}: {name}")
            ins = s.sess.get_inputs()
            if (len(ins) != 1 or ins[0].shape[-1:] != [inputs]
                    or not set(outputs) <= {o.name for o in s.sess.get_outputs()}):
                raise InputError(f"{bundle.root}: {name}: not a model of [N, {inputs}] "
                                  f"inputs with outputs {', '.join(outputs)}")
            return s

        self.behaviors = [session(m, d, ("action", "q")) for m in self.models["behaviors"]]
        self.selectors = [session(m, n * d, ("values",)) for m in self.models["selectors"]]
        self.bcq = session(self.models[BCQ], d, ("action", "q"))

    def name(self, kind: str, k: int) -> str:
        return f"{self.root}: {self.models[kind + 's'][k]}"

    @staticmethod
    def _run(sess, outputs, x):
        """``outputs`` of one batched call, each reshaped to ``x``'s leading axes."""
        x = np.asarray(x, np.float32)
        rows = x.reshape(-1, x.shape[-1])
        out = sess.run(list(outputs), {sess.sess.get_inputs()[0].name: rows})
        for name, o in zip(outputs, out, strict=True):
            if o.ndim < 1 or o.shape[0] != len(rows):
                raise BundleError(f"{sess.where}: {name} of shape {o.shape} for "
                                  f"{len(rows)} inputs")
        return [o.reshape((*x.shape[:-1], *o.shape[1:])) for o in out]

    def behavior(self, k: int, obs):
        actions, q = self._run(self.behaviors[k], ("action", "q"), obs)
        if not np.isfinite(q).all():  # -1e9 masks a non-admitted action: finite
            raise BundleError(f"{self.name('behavior', k)}: Q values of NaN or inf")
        return actions

    def selector_values(self, agent: int, inputs):
        return self._run(self.selectors[agent], ("values",), inputs)[0]


BACKENDS = {"numpy": NumpyModels, "onnxruntime": OrtModels}


def bundle_spec(bundle: Bundle):
    """The environment spec the bundle records (a one-line error when malformed)."""
    from mbmarl.envs.registry import EnvSpec

    return EnvSpec.from_dict(bundle.meta.get("env_spec"), f"{bundle.root}: env_spec")


def bundle_env(bundle: Bundle, field=None):
    """The environment the bundle was trained for; ``field`` points at the same field file
    where it lies on this machine (its hash must match the recorded one)."""
    from mbmarl.envs.registry import make_env

    spec = bundle_spec(bundle)
    if field is not None:
        if spec.env != "plume":
            raise InputError(f"--field: the bundle's environment {spec.env!r} has no field")
        spec = dataclasses.replace(spec, field=str(Path(field).resolve()))
    try:
        env = make_env(spec)
    except InputError as exc:
        if "has changed" in str(exc):
            raise InputError(f"{field or spec.field or 'default field'}: not the field this "
                              f"bundle was trained for (hash {spec.field_hash})") from None
        raise
    if (env.num_agents != bundle.num_agents or env.obs_dim != bundle.obs_dim
            or env.num_actions != int(bundle.meta["num_actions"])):
        raise InputError(f"{bundle.root}: bundle does not fit its own environment spec")
    return env


def check_missions(bundle: Bundle, missions: int, steps: int) -> None:
    """Refuse, before any work, a number of missions flown at once that cannot fit in memory
    (the estimate and the limit in one line)."""
    missions = _count(missions)
    nets = [*bundle.behaviors, *bundle.selectors, bundle.g]
    hidden = max(np.shape(layer["w"])[1] for net in nets for layer in net["layers"])
    check_flight(missions, bundle.num_agents, int(steps), bundle.obs_dim, hidden)


def check_flight(missions: int, n: int, steps: int, obs_dim: int, hidden: int,
                 more: float = 0.0) -> None:
    """Missions of ``n`` agents over ``steps`` steps (``more`` bytes of the runtime's own on
    top), refused before any work when their arrays cannot fit in memory or in XLA's int32
    sizes (the step draws are one array over every mission and step)."""
    from mbmarl.settings.limits import INT_LIMIT, check_memory, missions_bytes

    what = f"{missions:,} missions of {n} agents over {steps:,} steps"
    check_memory(missions_bytes(missions, n, steps, obs_dim, hidden)
                 + draws_bytes(missions, steps, n) + more, what)
    # a machine with the memory for more still cannot index it: XLA aborts the process
    if float(missions) * steps * (n * n + 12) >= INT_LIMIT:
        raise InputError(f"{what}: more link and key draws than one array may hold "
                          f"({INT_LIMIT:,}); fly fewer missions at once")


def draws_bytes(missions: int, steps: int, n: int) -> float:
    """What :func:`_step_draws` holds at its peak, measured (about 80 bytes a mission-step for
    the keys and their splits, and 21 a message: its uniform draw, the comparison, the bool
    that stays), with a margin."""
    return float(missions) * steps * (96 + 24 * n * n)


def _count(missions) -> int:
    if isinstance(missions, bool) or not isinstance(missions, int | np.integer) or missions < 1:
        raise InputError(f"missions must be a whole number >= 1, got {missions!r}")
    return int(missions)


def _launch(env, seed: int, missions: int):
    """``(params, mission keys, first observations [M, n, D], state, batched step)``: the
    missions' starts as the compiled evaluation draws them."""
    params = env.default_params()
    keys = mission_keys(seed, missions)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.vmap(loop.reset_key)(keys),
                                                                  params)
    return params, keys, np.asarray(obs), state, jax.jit(jax.vmap(env.step,
                                                                   in_axes=(0, 0, 0, None)))


def mission_keys(seed: int, missions: int):
    return jax.random.split(loop.phase_key(seed, "evaluate"), missions)


LINKS = {  # where a controller's act draws the link from its step's act key
    "pick": lambda k: pick_keys(k)[0],  # MBMARL: the first of the selector's pick keys
    "act": lambda k: k,  # the belief encoder: the act key itself
    "split": lambda k: jax.random.split(k)[0],  # infotaxis: the first of its split
}


@partial(jax.jit, static_argnums=(1, 2, 4))
def _step_draws(keys, horizon: int, n: int, p, link: str = "pick"):
    """``(env keys [M, T], link arrivals [M, T, receiver, sender])``: what each step of the
    compiled episode draws (the link at step t is what the controller's act at t sees), from
    the act key as :data:`LINKS` says the controller draws it."""
    steps = jax.vmap(lambda k: loop.per_step_keys(k, horizon))(keys)  # [M, T, 3]
    links = jax.vmap(jax.vmap(lambda k: arrivals(LINKS[link](k), n, p)))(steps[:, :, 0])
    return steps[:, :, 1], links


@dataclasses.dataclass
class Missions:
    success: np.ndarray  # [M, n]
    steps: np.ndarray  # [M, n]
    returns: np.ndarray  # [M, n]
    actions: list  # per step, [M, n] (only with record)
    decisions: int  # decisions made by agents still searching (all agents, all missions)
    seconds: float  # wall time of the whole simulation
    controller_seconds: float  # of which in the agents' receive / decide calls
    # with record: the first mission for a replay, ``trajectory [T + 1, n, D]`` and ``views``
    # as :func:`mbmarl.reporting.replay.replay_frames` reads them
    replay: dict | None = None


class Recorder:
    """The first mission of a flight, step by step, for a replay: the observations from the
    launch on, and after each step what the agents acted on (their behaviors, the link)."""

    def __init__(self, obs, n: int):
        self.obs, self.views, self.n = [np.array(obs[0])], {}, n

    def acted(self, received, **views) -> None:
        """Before a step: the messages that arrived for this decision ``[n, n]`` (``None``
        at the launch: every state known) and what else the agents show."""
        got = np.ones((self.n, self.n), bool) if received is None else np.asarray(received[0])
        for k, v in {"received": got, **views}.items():
            self.views.setdefault(k, []).append(np.array(v))

    def moved(self, obs) -> None:
        self.obs.append(np.array(obs[0]))

    def result(self) -> dict:
        return {"trajectory": np.stack(self.obs),
                "views": {k: np.stack(v) for k, v in self.views.items()}}


class Team:
    """The agents of one flight, over the missions flown at once: what :func:`fly_team` asks of
    every controller that reaches a robot (each agent's ``start`` / ``receive`` / ``decide``
    underneath; a team may batch its agents, as a policy bundle's GRU does).

    - ``start(o, arrived)``: the launch, ``o [M, n, D]`` every agent's first state and
      ``arrived [M, receiver, sender]`` the launch step's draw of the link -> actions ``[M, n]``;
    - ``step(o, arrived)``: after a step, the messages that arrived -> actions ``[M, n]``;
    - ``shown(t, arrived)``: ``(received or None, {view: array})`` for a replay;
    - ``link``: where the compiled controller draws the link from its act key (:data:`LINKS`);
    - ``prepare(keys, horizon)``: before the launch, the missions' keys (a team that draws
      what its compiled controller draws, as infotaxis's tie-breaks)."""

    link = "pick"
    searching = None  # [M, n] set by fly_team before each decision: the agents not yet done

    def prepare(self, keys, horizon: int) -> None:
        pass

    def start(self, o, arrived):
        raise NotImplementedError

    def step(self, o, arrived):
        raise NotImplementedError

    def shown(self, t: int, arrived):
        return arrived, {}


PROGRESS_S = 10.0  # a long flight says how far it is at most this often


def fly_team(team: Team, env, missions: int, comm_loss: float, seed: int = 0,
             record: bool = False, progress=None) -> Missions:
    """The one flight loop: ``missions`` missions at once on the compiled evaluation's keys and
    link, the team deciding before every step until every agent is done. ``progress(line)``:
    told every :data:`PROGRESS_S` seconds how many agents are still searching."""
    n, horizon = env.num_agents, int(env.max_steps)
    t0 = time.perf_counter()
    params, keys, o, state, step = _launch(env, seed, missions)
    env_keys, links = _step_draws(keys, horizon, n, comm_loss, team.link)
    team.prepare(keys, horizon)
    links = np.asarray(links)
    returns = np.zeros((missions, n), np.float32)
    recorded, decisions, controller = [], 0, 0.0
    done = np.zeros((missions, n), bool)
    watch = Recorder(o, n) if record else None
    said = time.perf_counter()
    for t in range(horizon):
        if progress is not None and time.perf_counter() - said > PROGRESS_S:
            said = time.perf_counter()
            progress(f"step {t}/{horizon}: {int((~done).sum())} of {done.size} agents still "
                     "searching")
        t_ctl = time.perf_counter()
        team.searching = ~done  # a done agent stays where it is: a team may skip its decision
        acts = team.start(o, links[:, 0]) if t == 0 else team.step(o, links[:, t])
        controller += time.perf_counter() - t_ctl
        decisions += int((~done).sum())
        if record:
            recorded.append(acts)
            received, views = team.shown(t, links[:, t])
            watch.acted(received, **views)
        obs, state, rewards, _, _ = step(env_keys[:, t], state, acts.astype(np.int32), params)
        o, returns = np.asarray(obs), returns + np.asarray(rewards)
        if record:
            watch.moved(o)
        done = np.asarray(state.done)
        if done.all():
            break  # every agent is done: nothing to decide
    return Missions(np.asarray(state.success), np.asarray(state.steps), returns, recorded,
                    decisions, time.perf_counter() - t0, controller,
                    watch.result() if record else None)


class BundleTeam(Team):
    """An MBMARL bundle's agents, each a runtime :class:`Agent` (every start state is known at
    launch, so the launch's link changes nothing)."""

    def __init__(self, agents):
        self.agents = agents

    def start(self, o, arrived):
        return np.stack([a.start(o) for a in self.agents], axis=-1)

    def step(self, o, arrived):
        n = len(self.agents)
        acts = np.empty(o.shape[:2], np.int64)
        for i, agent in enumerate(self.agents):
            for j in range(n):
                agent.receive(j, o[:, j], arrived[:, i, j])
            acts[:, i] = agent.decide(o[:, i])
        return acts

    def shown(self, t: int, arrived):
        return (arrived if t else None), {"behavior": np.array([a.behavior[0]
                                                               for a in self.agents])}


def fly(bundle: Bundle, env, missions: int, comm_loss: float, seed: int = 0, backend="numpy",
        switch_interval=None, epsilon: float = 0.0, record: bool = False) -> Missions:
    """``missions`` missions at once; every agent a runtime :class:`Agent`."""
    check_loss(comm_loss)
    check_missions(bundle, missions, int(env.max_steps))
    loop.phase_key(seed, "evaluate")  # a seed it cannot use, before any work
    models = (BACKENDS[backend] if isinstance(backend, str) else backend)(bundle)
    rng = np.random.default_rng(seed)
    try:
        agents = [Agent(bundle, i, models, switch_interval, epsilon, rng)
                  for i in range(env.num_agents)]
    except BundleError as exc:
        raise InputError(str(exc)) from None
    return fly_team(BundleTeam(agents), env, missions, comm_loss, seed, record)


def summary(m: Missions) -> dict:
    """The keys of ``mbmarl baseline`` (``trials``, kept for that) and ``missions`` (the same
    count, by its name here): any-agent and per-agent success, steps to the source of the
    first successful agent (mean and median over successful missions)."""
    any_ok = m.success.any(axis=1)
    first = np.where(m.success, m.steps, np.iinfo(np.int32).max).min(axis=1)[any_ok]
    agent_steps = np.maximum(m.steps.sum(axis=1), 1)
    return {
        "missions": int(len(any_ok)),
        "trials": int(len(any_ok)),
        "successes": int(any_ok.sum()),
        "success_rate": float(any_ok.mean()),
        "agent_success_rate": float(m.success.mean()),
        "mean_steps": float(first.mean()) if len(first) else None,
        "median_steps": float(np.median(first)) if len(first) else None,
        "avg_reward": float((m.returns.sum(axis=1) / agent_steps).mean()),
    }
