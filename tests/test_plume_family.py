"""The plume world over a bank of fields: one compiled step serves every field, and on field f
the bank steps exactly as the single-field environment of f."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MBMARL
from mbmarl.envs.base import EnvState
from mbmarl.envs.plume import PlumeEnv
from mbmarl.envs.plume_family import BankAgents, PlumeBankEnv
from mbmarl.fields.family import FamilySpec, as_cloud, draw_family
from mbmarl.fields.synth import PlumeConfig
from mbmarl.settings import limits
from mbmarl.support.errors import InputError

BASE = PlumeConfig(extent=(40.0, 40.0, 6.0), source=(8.0, 20.0, 2.0), spacing=2.0,
                   duration=240.0, average_window=40.0, average_snapshots=4)
AGENTS = 3


@pytest.fixture(scope="module")
def fields():
    drawn, _ = draw_family(FamilySpec(train=3, heldout=1, seed=2, base=BASE))
    return drawn["train"]


def _state(env, points, f):
    n = env.num_agents
    agents = BankAgents(jnp.asarray(points, jnp.int32), jnp.full(n, f, jnp.int32))
    return EnvState(agents, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros(n, jnp.int32),
                    jnp.zeros((), jnp.int32))


@pytest.mark.parametrize("wall", ["clip", "stay"])
def test_on_each_field_the_bank_steps_as_that_fields_own_environment(fields, wall):
    bank = PlumeBankEnv(fields, AGENTS, max_steps=40, wall=wall)
    bp = bank.default_params()
    step = jax.jit(bank.step)
    rng = np.random.default_rng(0)
    for f, fld in enumerate(fields):
        single = PlumeEnv(fld, AGENTS, step_size=bank.step_size,
                          detection_range=bank.detection_range, max_steps=40, wall=wall)
        sp = single.default_params()
        idx = single.start_indices[rng.integers(0, len(single.start_indices), AGENTS)]
        s_single = EnvState(jnp.asarray(idx), *_state(bank, idx, f)[1:])
        s_bank = _state(bank, idx + bank.point_offset[f], f)
        rewards = []
        for t in range(40):
            a = jnp.asarray(rng.integers(0, bank.num_actions, AGENTS), jnp.int32)
            key = jax.random.PRNGKey(t)
            o1, s_single, r1, d1, _ = single.step(key, s_single, a, sp)
            o2, s_bank, r2, d2, _ = step(key, s_bank, a, bp)
            np.testing.assert_array_equal(np.asarray(o1), np.asarray(o2))
            np.testing.assert_array_equal(np.asarray(r1), np.asarray(r2))
            np.testing.assert_array_equal(np.asarray(d1), np.asarray(d2))
            rewards.append(np.asarray(r1))
        assert len(np.unique(rewards)) > 1  # the walk met more than one kind of move
        np.testing.assert_array_equal(np.asarray(s_bank.agent.point) - bank.point_offset[f],
                                      np.asarray(s_single.agent))


def test_one_compiled_step_serves_every_field_and_resets_draw_them_all(fields):
    bank = PlumeBankEnv(fields, AGENTS, max_steps=20)
    bp = bank.default_params()
    traces = []

    def step(key, state, actions, params):
        traces.append(1)
        return bank.step(key, state, actions, params)

    compiled = jax.jit(step)
    a = jnp.zeros(AGENTS, jnp.int32)
    for f in range(bank.num_fields):
        compiled(jax.random.PRNGKey(f), _state(bank, [bank.point_offset[f]] * AGENTS, f), a, bp)
    assert len(traces) == 1
    obs, states = jax.vmap(bank.reset, in_axes=(0, None))(
        jax.random.split(jax.random.PRNGKey(0), 300), bp)
    drawn = np.asarray(states.agent.field)
    assert (drawn == drawn[:, :1]).all()  # one field per episode
    assert set(drawn[:, 0]) == set(range(bank.num_fields))
    for f in range(bank.num_fields):  # every start is one of that field's own starts
        points = np.asarray(states.agent.point)[drawn[:, 0] == f] - bank.point_offset[f]
        assert np.isin(points, bank.envs[f].start_indices).all()


def test_clouds_of_one_box_share_a_bank(fields):
    clouds = [as_cloud(f, 0.6, np.random.default_rng(i)) for i, f in enumerate(fields)]
    bank = PlumeBankEnv(clouds, AGENTS)
    assert bank.default_params().points.shape[0] == sum(c.n for c in clouds)


def test_an_empty_bank_other_boxes_and_a_bank_too_large_are_one_line(fields, monkeypatch):
    with pytest.raises(InputError, match="at least one field"):
        PlumeBankEnv([], AGENTS)
    small = PlumeConfig(extent=(30.0, 40.0, 6.0), source=(8.0, 20.0, 2.0), spacing=2.0,
                        duration=240.0, average_window=40.0, average_snapshots=4)
    other = draw_family(FamilySpec(train=1, heldout=1, seed=3, base=small))[0]["train"]
    with pytest.raises(InputError, match="different boxes"):
        PlumeBankEnv([*fields, *other], AGENTS)
    monkeypatch.setattr(limits, "machine_memory", lambda: 1000.0)
    with pytest.raises(InputError, match=r"a bank of 3 fields needs about .* more than"):
        PlumeBankEnv(fields, AGENTS)


def test_a_family_is_an_environment_by_name_with_its_split_and_hash(small_family):
    from mbmarl.envs.registry import env_spec, make_env
    from mbmarl.fields.family import load_family

    train = make_env(env_spec("plume-family", small_family, agents=2, max_steps=30))
    held = make_env(env_spec("plume-family", small_family, agents=2, max_steps=30,
                             split="heldout"))
    assert (train.num_fields, held.num_fields, train.spec.split) == (2, 1, "train")
    assert train.spec.field_hash != held.spec.field_hash
    assert make_env(train.spec.to_dict()) is train  # a recorded spec rebuilds it
    assert "split" not in env_spec("plume").to_dict()  # specs recorded before it are unchanged
    _, fields = load_family(small_family, "heldout")
    assert held.fields[0].digest == fields[0].digest
    for bad, message in [({"split": "test"}, "unknown split"), ({"field": None}, "needs --field")]:
        with pytest.raises(InputError, match=message):
            env_spec("plume-family", **{"field": small_family, **bad})
    with pytest.raises(InputError, match="plume-family only"):
        env_spec("plume", split="train")


def test_infotaxis_is_refused_on_a_bank_and_collection_runs_on_one(small_family, tmp_path,
                                                                      capsys):
    from mbmarl import cli

    base = ["--env", "plume-family", "--field", str(small_family), "--max-steps", "20"]
    assert cli.main(["baseline", INFOTAXIS, *base, "--trials", "2"]) == 2
    assert "one-field" in capsys.readouterr().err
    assert cli.main(["collect", *base, "--agents", "2", "--episodes", "2", "--hidden", "16",
                     "--batch-size", "8", "--learning-starts", "16", "--out",
                     str(tmp_path / "data"), "--json"]) == 0
    from mbmarl.artifacts.data import load_dataset

    ds = load_dataset(tmp_path / "data")
    assert ds.meta["env_spec"]["env"] == "plume-family" and len(ds) > 0


@pytest.mark.slow  # the whole pipeline compiled for the bank: about a minute and a half
def test_the_pipeline_trains_mbmarl_over_a_family(small_family, tmp_path, capsys):
    import json

    from mbmarl import cli

    assert cli.main(["run", "--preset", "smoke", "--env", "plume-family", "--field",
                     str(small_family), "--set", "algorithms=[mbmarl, gradient]", "--runs-dir",
                     str(tmp_path), "--name", "fam", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["algorithms"]) == {MBMARL, GRADIENT}
    saved = json.loads((tmp_path / "fam" / "config.json").read_text())
    assert saved["env_spec"]["split"] == "train" and saved["env_spec"]["env"] == "plume-family"
    # trained on the train split, evaluated on the held-out one (and refused where sizes differ)
    run = str(tmp_path / "fam")
    assert cli.main(["evaluate", run, "--split", "heldout", "--trials", "2", "--json"]) == 0
    held = json.loads(capsys.readouterr().out)
    assert held[MBMARL]["trials"] == 2
    assert cli.main(["evaluate", run, "--env", "grid", "--trials", "2"]) == 2
    assert "the run was trained with 4 and 6" in capsys.readouterr().err
