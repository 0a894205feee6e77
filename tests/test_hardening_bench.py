"""Issue 39, case 9 and its neighbours: ``mbmarl bench`` works and is bounded. ``bench online``
failed for every input (its learners were given a dict where they read ``RunInputs``); sizes
are estimated before anything is allocated, agent and seed counts are bounded with one line;
a field the environment cannot search at its own spacing is not blamed on a step size nobody
gave; ``baseline --plot`` to a file that cannot be a figure is refused before the trials."""

from __future__ import annotations

import importlib.util
import json

import jax
import pytest
from hostile import refused

from mbmarl import cli
from mbmarl.algos import registry
from mbmarl.algos.registry import MAAC, MBMARL, REINFORCE
from mbmarl.cli.bench import benchmarks_dir
from mbmarl.envs import PlumeEnv


def _script(name: str):
    """A benchmark script as a module (they live in the checkout, not in the package)."""
    spec = importlib.util.spec_from_file_location(name, benchmarks_dir() / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_online_learner_starts_from_the_benchmarks_inputs(small_field):
    bench = _script("bench_online")
    env = PlumeEnv(small_field, 2, max_steps=3)
    online = [a for a in registry.algorithms() if a.learns_online]
    assert {MBMARL, MAAC, REINFORCE} <= {a.name for a in online}
    for algo in online:
        init, _ = algo.make_trainer(env, env.default_params(), algo.config())
        carry = init(jax.random.PRNGKey(0), bench._inputs(algo, env, 3, 0.5))
        assert jax.tree_util.tree_leaves(carry), algo.name


@pytest.mark.slow  # compiles MBMARL's training chunk: about 20 s of CPU
def test_bench_online_json_on_a_tiny_input(capsys):
    argv = ["bench", "online", "--json", "--algorithms", MBMARL, "--seeds", "1", "2",
            "--agents", "2", "--max-steps", "2", "--set", "mbmarl.hidden=[8]"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    out = json.loads(capsys.readouterr().out)
    assert [(r["algorithm"], r["seeds"]) for r in out["results"]] == [(MBMARL, 1), (MBMARL, 2)]
    assert all(r["agent_steps_per_s"] > 0 for r in out["results"])
    assert out["agents"] == 2 and out["max_steps"] == 2


@pytest.mark.parametrize("argv, says", [
    (["env", "--agents", "3000000"], "GiB of memory"),  # 12 GB of actions before
    (["env", "--agents", "1000000000"], "GiB of memory"),  # XLA crashed
    (["env", "--repeats", "1000000"], "--repeats"),
    (["env", "--agents", "0"], ">= 1"),
    (["online", "--seeds", "100000"], "at most 4096 seeds"),  # 12+ minutes before
    (["online", "--seeds", "1", "--agents", "3000000"], "GiB of memory"),
    (["online", "--seeds", "4", "--episodes", "1000000"], "agent-steps in one timed call"),
])  # fmt: skip
def test_bench_sizes_are_refused_before_any_work(tmp_path, capsys, argv, says):
    refused(["bench", *argv], tmp_path, capsys, says)


def test_bench_env_counts_are_bounded_on_any_machine(tmp_path, capsys, monkeypatch):
    from mbmarl.settings import limits

    monkeypatch.setattr(limits, "machine_memory", lambda: 1 << 50)  # memory is no bound here
    refused(["bench", "env", "--agents", "1000", "--steps", "3000000"], tmp_path, capsys,
            "3000000000 agent-steps", "int32")


def test_bench_env_does_not_blame_a_step_size_nobody_gave(tmp_path, capsys, write_csv):
    """One point 2e7 away on a line of points 1 apart: float32 positions cannot resolve the
    field's own spacing (the step when none is given) across it."""
    rows = [(x, 0.0, x / 9) for x in range(10)] + [(2e7, 0.0, 0.0)]
    path = write_csv("line.csv", ["x", "y", "c"], rows)
    line = refused(["bench", "env", "--field", str(path), "--agents", "2", "--steps", "2"],
                   tmp_path, capsys)
    assert not line.startswith("mbmarl: error: step_size"), line  # it opens with the field
    assert "'line'" in line and "spacing 1" in line, line


def test_baseline_plot_to_a_non_figure_is_refused_before_the_trials(tmp_path, capsys,
                                                                    monkeypatch):
    from mbmarl.pipeline import searchers

    monkeypatch.setattr(searchers, "run_searcher", lambda *a, **k: pytest.fail("trials ran"))
    refused(["baseline", "random", "--trials", "2", "--max-steps", "5",
             "--plot", str(tmp_path / "x.txt")], tmp_path, capsys, ".png")
