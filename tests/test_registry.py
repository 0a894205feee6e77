"""The algorithm registry (an extra algorithm runs through the unchanged pipeline), capability
checks before any work, and independent random streams per (seed, phase)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos import registry
from mbmarl.algos.dqn import DQNConfig, collect
from mbmarl.algos.registry import GRADIENT, MAAC, MBMARL
from mbmarl.core import loop
from mbmarl.core.rollout import Controller
from mbmarl.envs.grid import GridEnv
from mbmarl.envs.registry import ENV_NAMES, ENVS, env_spec, make_env
from mbmarl.pipeline import RunConfig
from mbmarl.support.errors import InputError

# ---- an extra algorithm: one file's worth of code plus one register() call --------------------


@dataclass(frozen=True)
class BanditConfig:
    lr: float = 0.2
    epsilon: float = 0.3

    def validate(self):
        if not (0 < self.lr <= 1 and 0 <= self.epsilon <= 1):
            raise InputError("impossible bandit parameter(s): lr, epsilon")


def make_bandit(env, env_params, cfg: BanditConfig):
    """All agents share one running mean of the reward of each action (state-blind)."""

    def init(key, inputs=None):
        return {"q": jnp.zeros(env.num_actions), "episodes": jnp.zeros((), jnp.int32)}

    def act(key, carry, ep, obs):
        q = jnp.broadcast_to(carry["q"], (env.num_agents, env.num_actions))
        return loop.epsilon_greedy(key, q, cfg.epsilon), ep

    def learn(key, carry, ep, s: loop.Step):
        hit = jax.nn.one_hot(s.actions, env.num_actions) * s.active[:, None]
        total = hit.sum(0)
        mean_r = (hit * s.rewards[:, None]).sum(0) / jnp.maximum(total, 1)
        q = jnp.where(total > 0, carry["q"] + cfg.lr * (mean_r - carry["q"]), carry["q"])
        return {**carry, "q": q}, ep, None

    def end(key, carry, ep, outs, state):
        return {**carry, "episodes": carry["episodes"] + 1}, {}

    hooks = loop.Hooks(lambda k, c, o: (), act, learn, end=end)

    def episode(carry, key, inputs):
        carry, metrics, *_ = loop.run_episode(env, env_params, hooks, carry, key, env.max_steps)
        return carry, metrics

    return init, loop.episode_chunks(episode)


def bandit_controller(params, inputs, cfg, env):
    def act(key, s, obs):
        return jnp.full(obs.shape[0], jnp.argmax(params["q"]), jnp.int32), s

    return Controller(lambda k, o: (), act)


BANDIT = registry.Algorithm(
    name="bandit",
    summary="a state-blind running mean of each action's reward (test only)",
    config=BanditConfig,
    make_trainer=make_bandit,
    params=lambda carry: carry,
    controller=bandit_controller,
    default=False,
)


@pytest.fixture
def bandit():
    registry.register(BANDIT)
    yield BANDIT
    registry.unregister("bandit")


def _run_args(tmp_path, *extra):
    return [
        "run", "--env", "grid", "--agents", "2", "--max-steps", "20", "--seeds", "2",
        "--online-episodes", "4", "--eval-trials", "3", "--set", "chunk=2",
        "--runs-dir", str(tmp_path), "--name", "extra", "--json", *extra,
    ]  # fmt: skip


def test_an_extra_algorithm_is_trained_saved_reloaded_and_evaluated(bandit, tmp_path, capsys):
    rc = cli.main(_run_args(tmp_path, "--set", "algorithms=[bandit]", "--set", "bandit.lr=0.5"))
    out, err = capsys.readouterr()
    assert rc == 0, err
    summary = json.loads(out)
    assert list(summary["algorithms"]) == ["bandit"]
    run = tmp_path / "extra"
    saved = json.loads((run / "config.json").read_text())["run"]
    assert saved["bandit"] == {"lr": 0.5, "epsilon": 0.3}
    with np.load(run / "seed_1/params.npz") as z:
        names = set(z.files)
    assert any(n.startswith("bandit") for n in names)
    rows = [json.loads(x) for x in (run / "metrics/online.jsonl").read_text().splitlines()]
    assert len(rows) == 2 * 4 and {r["algo"] for r in rows} == {"bandit"}
    rc = cli.main(["evaluate", str(run), "--trials", "3", "--json"])
    ev = json.loads(capsys.readouterr().out)
    assert rc == 0 and set(ev) == {"bandit"} and ev["bandit"]["trials"] == 6


def test_a_section_of_an_unregistered_algorithm_is_refused(tmp_path, capsys):
    rc = cli.main(_run_args(tmp_path, "--set", "bandit.lr=0.5"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "bandit" in err[0]
    assert not any(tmp_path.iterdir())


def test_registry_refuses_duplicates_and_unknown_names(bandit):
    with pytest.raises(ValueError, match="registered already"):
        registry.register(BANDIT)
    with pytest.raises(InputError, match="unknown algorithm 'nope'"):
        registry.get("nope")


# ---- capabilities are checked before any work ------------------------------------------------


def test_default_algorithms_the_env_cannot_serve_are_dropped_with_a_note():
    notes = []
    chosen = [a.name for a in RunConfig(env="grid").chosen(notes.append)]
    assert GRADIENT not in chosen and MBMARL in chosen
    assert any(GRADIENT in n and "concentration" in n for n in notes)
    assert GRADIENT in [a.name for a in RunConfig(env="plume").chosen()]


def test_an_explicit_algorithm_the_env_cannot_serve_fails_at_once(tmp_path, capsys):
    rc = cli.main(_run_args(tmp_path, "--set", "algorithms=[mbmarl, gradient]"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and GRADIENT in err[0] and "concentration" in err[0]
    assert not any(tmp_path.iterdir())  # nothing collected, nothing written


@pytest.mark.parametrize("name", ENV_NAMES)
def test_every_env_carries_a_frozen_spec_with_its_capabilities(name, small_family):
    spec = env_spec(name, small_family if ENVS[name].family else None, agents=1, max_steps=5)
    env = make_env(spec)
    assert env.spec.env == name and env.spec.max_steps == 5
    with pytest.raises(AttributeError):
        env.spec.agents = 3
    assert ("concentration" in env.spec.capabilities) == (env.obs_dim == 4)
    assert make_env(env.spec.to_dict()).spec == env.spec


# ---- random streams ----------------------------------------------------------------------------


def _starts(env, episode_key):
    return np.asarray(env.reset(loop.reset_key(episode_key), env.default_params())[0])


def test_phases_start_from_different_positions():
    env = GridEnv(num_agents=3, size=30, max_steps=5)
    seed = 4
    ds, _ = collect(env, DQNConfig(episodes=1, hidden=(8,), batch_size=4, learning_starts=4),
                    seed=seed)
    first = (ds["episode"] == 0) & (ds["step"] == 0)
    collected = ds["obs"][first][np.argsort(ds["agent"][first])]
    collect_key = loop.run_keys(loop.phase_key(seed, "collect"), 1)[1][0]
    np.testing.assert_array_equal(collected, _starts(env, collect_key))  # what collect did

    starts = {"collect": collected}
    for algo in registry.algorithms():
        key = loop.run_keys(loop.phase_key(seed, "online", algo.name), 1)[1][0]
        starts[f"online/{algo.name}"] = _starts(env, key)
    trial0 = jax.random.split(loop.phase_key(seed, "evaluate"), 1)[0]  # as run_seed_trials
    starts["evaluate"] = _starts(env, trial0)
    names = list(starts)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.array_equal(starts[a], starts[b]), (a, b)


def test_phase_keys_differ_by_seed_phase_and_name():
    keys = [
        loop.phase_key(s, p, n)
        for s in (0, 1)
        for p in loop.PHASES
        for n in (None, MBMARL, MAAC)
    ]
    raw = {tuple(np.asarray(jax.random.key_data(k)).ravel().tolist()) for k in keys}
    assert len(raw) == len(keys)


def test_the_wall_rule_is_recorded_only_when_it_is_not_the_papers(tmp_path):
    """Specs and run configs made before the rule existed keep their exact form (and so every
    reproduction cell its key); "clip" is the paper's rule spelled out, not a new setting."""
    from mbmarl.envs.registry import EnvSpec, env_spec, make_env
    from mbmarl.pipeline.run_config import RunConfig

    assert "wall" not in env_spec("plume").to_dict()
    assert env_spec("plume", wall="clip") == env_spec("plume")
    stay = env_spec("plume", agents=1, wall="stay")
    assert EnvSpec.from_dict(stay.to_dict()) == stay and make_env(stay).wall == "stay"
    assert make_env(env_spec("plume", agents=1)).wall == "clip"
    assert "wall" not in RunConfig().to_dict() and "wall" not in RunConfig(wall="clip").to_dict()
    cfg = RunConfig.from_dict({"wall": "stay", "agents": 1})
    assert RunConfig.from_dict(cfg.to_dict()) == cfg and cfg.env_spec().wall == "stay"
    for bad, msg in (({"name": "grid", "wall": "stay"}, "plume environment only"),
                     ({"wall": "bounce"}, "unknown wall rule")):
        with pytest.raises(InputError, match=msg):
            env_spec(**bad)
