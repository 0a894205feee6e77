"""``mbmarl deploy simulate BUNDLE``: missions flown by the robot runtime against the environment.

Each agent runs :class:`mbmarl.runtime.Agent` (numpy, or the bundle's ONNX models through
onnxruntime); the environment is the library's JAX step, batched over missions. The simulator
plays the lossy link: after every step each directed message is lost with probability p (numpy's
generator, seeded), and what arrives is handed to the receiver's ``receive``.

Starts and environment randomness follow the compiled evaluation exactly (mission m uses the
m-th key of ``split(phase_key(seed, "evaluate"), missions)`` as :func:`mbmarl.rollout.rollout`
does), so with a deterministic link (p = 0 or 1) and greedy selectors a simulated mission is
the JAX controller's episode, step for step.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from mbmarl import loop
from mbmarl.algos.registry import BCQ
from mbmarl.errors import MbmarlError
from mbmarl.runtime import Agent, Bundle, BundleError, NumpyModels


def load_bundle(path) -> Bundle:
    try:
        return Bundle.load(path)
    except BundleError as exc:
        raise MbmarlError(str(exc)) from None


class OrtModels:
    """The bundle's ONNX models in onnxruntime, with :class:`NumpyModels`' calls."""

    def __init__(self, bundle: Bundle):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one small robot core; also fair to the numpy runtime
        root, models = bundle.root, bundle.meta["models"]

        def session(name):
            return ort.InferenceSession(str(root / name), opts, providers=["CPUExecutionProvider"])

        self.behaviors = [session(m) for m in models["behaviors"]]
        self.selectors = [session(m) for m in models["selectors"]]
        self.bcq = session(models[BCQ])

    @staticmethod
    def _run(sess, output, x):
        x = np.asarray(x, np.float32)
        out = sess.run([output], {sess.get_inputs()[0].name: x.reshape(-1, x.shape[-1])})[0]
        return out.reshape((*x.shape[:-1], *out.shape[1:]))

    def behavior(self, k: int, obs):
        return self._run(self.behaviors[k], "action", obs)

    def selector_values(self, agent: int, inputs):
        return self._run(self.selectors[agent], "values", inputs)


BACKENDS = {"numpy": NumpyModels, "onnxruntime": OrtModels}


def bundle_env(bundle: Bundle, field=None):
    """The environment the bundle was trained for; ``field`` points at the same field file
    where it lies on this machine (its hash must match the recorded one)."""
    from mbmarl.envs.registry import EnvSpec, make_env

    spec = EnvSpec.from_dict(bundle.meta.get("env_spec"), f"{bundle.root}: env_spec")
    if field is not None:
        if spec.env != "plume":
            raise MbmarlError(f"--field: the bundle's environment {spec.env!r} has no field")
        spec = dataclasses.replace(spec, field=str(Path(field).resolve()))
    try:
        env = make_env(spec)
    except MbmarlError as exc:
        if "has changed" in str(exc):
            raise MbmarlError(f"{field or spec.field or 'default field'}: not the field this "
                              f"bundle was trained for (hash {spec.field_hash})") from None
        raise
    if env.num_agents != bundle.num_agents or env.obs_dim != bundle.obs_dim:
        raise MbmarlError(f"{bundle.root}: bundle does not fit its own environment spec")
    return env


def mission_keys(seed: int, missions: int):
    return jax.random.split(loop.phase_key(seed, "evaluate"), missions)


@dataclasses.dataclass
class Missions:
    success: np.ndarray  # [M, n]
    steps: np.ndarray  # [M, n]
    returns: np.ndarray  # [M, n]
    actions: list  # per step, [M, n] (only with record)
    decisions: int  # decisions made by agents still searching (all agents, all missions)
    seconds: float  # wall time of the whole simulation
    controller_seconds: float  # of which in the agents' receive / decide calls


def fly(bundle: Bundle, env, missions: int, comm_loss: float, seed: int = 0, backend="numpy",
        switch_interval=None, epsilon: float = 0.0, record: bool = False) -> Missions:
    """``missions`` missions at once; every agent a runtime :class:`Agent`."""
    if not 0.0 <= comm_loss <= 1.0:
        raise MbmarlError(f"comm loss must be in [0, 1], got {comm_loss}")
    if missions < 1:
        raise MbmarlError(f"missions must be >= 1, got {missions}")
    params, n, horizon = env.default_params(), env.num_agents, int(env.max_steps)
    models = (BACKENDS[backend] if isinstance(backend, str) else backend)(bundle)
    rng = np.random.default_rng(seed)
    try:
        agents = [Agent(bundle, i, models, switch_interval, epsilon, rng) for i in range(n)]
    except BundleError as exc:
        raise MbmarlError(str(exc)) from None
    t0 = time.perf_counter()
    keys = jax.vmap(lambda k: jax.random.split(k, 4))(mission_keys(seed, missions))
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys[:, 0], params)
    env_keys = jax.vmap(
        lambda k: jax.vmap(lambda s: jax.random.split(s, 3)[1])(jax.random.split(k, horizon))
    )(keys[:, 2])
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    o = np.asarray(obs)
    t_ctl = time.perf_counter()
    acts = np.stack([a.start(o) for a in agents], axis=-1)
    controller = time.perf_counter() - t_ctl
    returns = np.zeros((missions, n), np.float32)
    recorded, decisions = [], missions * n
    for t in range(horizon):
        if record:
            recorded.append(acts)
        obs, state, rewards, _, _ = step(env_keys[:, t], state, acts.astype(np.int32), params)
        o, returns = np.asarray(obs), returns + np.asarray(rewards)
        arrived = rng.random((missions, n, n)) >= comm_loss  # [mission, receiver, sender]
        done = np.asarray(state.done)
        if done.all():
            break  # every agent of every mission is done: later steps change nothing
        acts = np.empty((missions, n), np.int64)
        t_ctl = time.perf_counter()
        for i, agent in enumerate(agents):
            for j in range(n):
                agent.receive(j, o[:, j], arrived[:, i, j])
            acts[:, i] = agent.decide(o[:, i])
        controller += time.perf_counter() - t_ctl
        decisions += int((~done).sum())
    return Missions(np.asarray(state.success), np.asarray(state.steps), returns, recorded,
                    decisions, time.perf_counter() - t0, controller)


def summary(m: Missions) -> dict:
    """The keys of ``mbmarl baseline``: any-agent and per-agent success, steps to the source
    of the first successful agent (mean and median over successful missions)."""
    any_ok = m.success.any(axis=1)
    first = np.where(m.success, m.steps, np.iinfo(np.int32).max).min(axis=1)[any_ok]
    agent_steps = np.maximum(m.steps.sum(axis=1), 1)
    return {
        "trials": int(len(any_ok)),
        "successes": int(any_ok.sum()),
        "success_rate": float(any_ok.mean()),
        "agent_success_rate": float(m.success.mean()),
        "mean_steps": float(first.mean()) if len(first) else None,
        "median_steps": float(np.median(first)) if len(first) else None,
        "avg_reward": float((m.returns.sum(axis=1) / agent_steps).mean()),
    }
