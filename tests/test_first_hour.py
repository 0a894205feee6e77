"""What a new user meets first (issue 24): typos answered with the nearest name, a field
written in the format its suffix names, no confidence interval over one seed."""

from __future__ import annotations

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, REINFORCE
from mbmarl.fields import load_field, save_field
from mbmarl.pipeline import RunConfig
from mbmarl.support.errors import InputError


@pytest.mark.parametrize("data, near", [
    ({"selectr": {"hidden": [8]}}, "did you mean 'selector'?"),
    ({"selector": {"hiden": [8]}}, "did you mean 'selector.hidden'?"),
    ({"agnets": 2}, "did you mean 'agents'?"),
])  # fmt: skip
def test_an_unknown_option_names_the_nearest(data, near):
    with pytest.raises(InputError, match="unknown option") as exc:
        RunConfig.from_dict(data)
    assert near in str(exc.value)
    assert "sections" not in str(exc.value)  # an internal field, not a user's option


def test_the_valid_names_list_the_registry_sections():
    with pytest.raises(InputError) as exc:
        RunConfig.from_dict({"zzz": 1})
    assert "selector" in str(exc.value) and "did you mean" not in str(exc.value)


def test_a_field_is_written_as_its_suffix_says(small_field, tmp_path):
    back = load_field(save_field(small_field, tmp_path / "leak.csv"))
    np.testing.assert_allclose(back.points, small_field.points, rtol=1e-8)
    np.testing.assert_allclose(back.conc, small_field.conc, rtol=1e-8)
    with pytest.raises(InputError, match="written as .npz or .csv"):
        save_field(small_field, tmp_path / "leak.bin")
    assert not (tmp_path / "leak.bin").exists()


def test_field_generate_refuses_a_suffix_before_any_work(tmp_path, capsys):
    out = tmp_path / "leak.nc"
    assert cli.main(["field", "generate", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NetCDF is read, not written" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_no_confidence_interval_over_one_seed():
    from mbmarl.pipeline.run_report import _cell
    from mbmarl.reproduce.paper_report import fmt_stat, seed_stat

    assert _cell([0.5])["ci95"] is None and _cell([0.5, 0.7])["ci95"] > 0
    one = seed_stat([0.5])
    assert one["ci95"] is None and fmt_stat(one) == "0.5 (n=1)"
    assert "±" in fmt_stat(seed_stat([0.5, 0.7]))


def test_every_run_and_baseline_option_has_help_text():
    from mbmarl.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in ("run", "baseline", "evaluate"):
        bare = [a.option_strings or [a.dest] for a in sub.choices[name]._actions
                if not a.help and a.dest != "help"]
        assert not bare, (name, bare)


def test_tables_are_not_cut_when_stdout_is_not_a_terminal(capsys):
    from mbmarl.cli.common import table

    long = "x" * 150
    table("t", [("quantity " + long, 1.0)])
    assert long in capsys.readouterr().out  # rich cuts at 80 columns without a terminal


def test_curve_figures_say_they_are_smoothed(tmp_path, monkeypatch):
    import matplotlib.axes

    from mbmarl.reporting.plots import plot_curves

    labels = []
    monkeypatch.setattr(matplotlib.axes.Axes, "set_ylabel",
                        lambda self, text, *a, **k: labels.append(text))
    plot_curves({"a": [np.arange(30.0)]}, tmp_path / "c.png", "reward", "t", window=10)
    assert labels == ["reward\n(10-episode moving average)"]


def test_the_smoke_preset_is_a_valid_tiny_run_and_leaves_the_paper_preset_alone():
    from mbmarl.pipeline.presets import preset_values

    cfg = RunConfig.from_dict(preset_values("smoke"))
    cfg.validate()
    assert cfg.agents == 2 and cfg.max_steps == 50 and cfg.seeds == 1
    assert preset_values("paper") == {}  # the paper's values are the defaults, untouched


def test_the_table_preset_is_the_former_default_job():
    """docs/pipeline.md's full table was made by the default job up to 93b0b66: five
    algorithms, 100 collection, online and evaluation episodes, everything else the default."""
    import dataclasses

    from mbmarl.pipeline.presets import preset_values

    default = RunConfig()
    assert [a.name for a in default.chosen()] == [MBMARL, BCQ, GRADIENT]
    former = dataclasses.replace(
        default, online_episodes=100, eval_trials=100,
        collect=dataclasses.replace(default.collect, episodes=100),
        algorithms=(MBMARL, BCQ, MAAC, REINFORCE, GRADIENT))
    assert RunConfig.from_dict(preset_values("table")) == former


def test_the_command_keeps_a_compilation_cache_unless_told_not_to(monkeypatch, tmp_path):

    import mbmarl.cli as cli_mod

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    cli_mod._compile_cache()
    import os

    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "mbmarl" / "jax")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("MBMARL_COMPILE_CACHE", "0")
    cli_mod._compile_cache()
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ
