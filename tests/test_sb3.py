"""``mbmarl.adapters.sb3``: SB3's own checks of a VecEnv's step, the copies' episodes against
the Gymnasium adapter's, and PPO and DQN training through it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import DQN, PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor  # noqa: E402

from mbmarl.adapters.gymnasium import MbmarlEnv  # noqa: E402
from mbmarl.adapters.sb3 import SB3VecEnv  # noqa: E402
from mbmarl.support.errors import InputError  # noqa: E402


@pytest.fixture(autouse=True)
def _sb3_logs_in_tmp(tmp_path, monkeypatch):
    """stable-baselines3 makes a logger folder per model (``$SB3_LOGDIR``, else a new
    ``SB3-<date>`` folder in the system's temp dir): keep it in the test's own folder."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3-logs"))

GRID = {"name": "grid", "max_steps": 12}  # short episodes: many ends, some cut by the limit


def test_copies_are_the_single_env_episodes_with_sb3_end_markers():
    venv = SB3VecEnv(3, **GRID)
    assert isinstance(venv, VecEnv) and venv.num_envs == 3
    venv.seed(40)
    obs = venv.reset()
    singles = [MbmarlEnv(**GRID) for _ in range(3)]
    want = [e.reset(seed=40 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(want))
    rng = np.random.default_rng(0)
    live = [True] * 3
    ends = truncations = 0
    for _ in range(30):
        acts = rng.integers(0, venv.action_space.n, 3)
        obs, rew, done, infos = venv.step(acts)
        assert rew.dtype == np.float32 and done.dtype == bool
        for i, env in enumerate(singles):
            if not live[i]:
                continue  # after its first episode copy i runs on its own key stream
            o, r, term, trunc, info = env.step(int(acts[i]))
            assert rew[i] == np.float32(r) and done[i] == (term or trunc)
            assert infos[i]["is_success"] == info["is_success"]
            if done[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (trunc and not term)
                ends += 1
                truncations += trunc
                live[i] = False
            else:
                np.testing.assert_array_equal(obs[i], o)
                assert "terminal_observation" not in infos[i]
    assert ends == 3 and truncations >= 1  # every copy's first episode ended, one at the limit


def test_bad_actions_and_per_copy_methods_are_one_line_errors():
    venv = SB3VecEnv(2, **GRID)
    venv.reset()
    with pytest.raises(InputError, match="actions must be 2 integers"):
        venv.step(np.array([0, 99]))
    with pytest.raises(InputError, match="env_method"):
        venv.env_method("reset")
    assert venv.get_attr("render_mode") == [None, None]
    assert venv.env_is_wrapped(VecMonitor, indices=[1]) == [False]


def _params(model):
    return [p.detach().clone() for p in model.policy.parameters()]


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_sb3_trains_through_the_bridge(algo):
    env = VecMonitor(SB3VecEnv(4, **GRID))
    if algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0,
                    policy_kwargs={"net_arch": [16]}, device="cpu")
    else:
        model = DQN("MlpPolicy", env, learning_starts=32, train_freq=4, batch_size=16,
                    buffer_size=500, seed=0, policy_kwargs={"net_arch": [16]}, device="cpu")
    before = _params(model)
    model.learn(256)
    assert model.num_timesteps >= 256
    changed = [not np.array_equal(a.numpy(), b.detach().numpy())
               for a, b in zip(before, model.policy.parameters(), strict=True)]
    assert any(changed), "no parameter moved: nothing was trained"
    # VecMonitor saw whole episodes (12 steps at most) and SB3 recorded their success flags
    assert len(model.ep_info_buffer) > 0 and all(e["l"] <= 12 for e in model.ep_info_buffer)
    assert len(model.ep_success_buffer) == len(model.ep_info_buffer)
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (4,)
