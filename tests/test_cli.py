"""The ``mbmarl`` command, run in-process (numbers on stdout, one JSON object with --json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.registry import GRADIENT, REINFORCE
from mbmarl.fields import load_field, save_field


def _run_json(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0]), err


def test_field_stats_json_on_default_field(capsys, default_fld):
    stats, _ = _run_json(capsys, ["field", "stats", "--json"])
    assert {"points", "bounds", "source", "max_concentration", "near_zero_fraction",
            "local_maxima"} <= set(stats)
    assert "local_maxima_points" not in stats
    assert stats["points"] == default_fld.n
    np.testing.assert_allclose(stats["bounds"], default_fld.bounds())
    np.testing.assert_allclose(stats["source"], default_fld.source)
    assert stats["max_concentration"] == pytest.approx(default_fld.max_concentration)
    near_zero = float((default_fld.conc < 1e-3 * default_fld.max_concentration).mean())
    assert stats["near_zero_fraction"] == pytest.approx(near_zero)
    # the default field is meant to be sparse and to have local maxima away from the source
    assert 0.0 < stats["near_zero_fraction"] < 1.0
    assert isinstance(stats["local_maxima"], int) and stats["local_maxima"] >= 1


def test_field_stats_all_maxima_lists_them(capsys, tmp_path, small_field):
    path = save_field(small_field, tmp_path / "small.npz")
    stats, _ = _run_json(capsys, ["field", "stats", "--field", str(path), "--all-maxima",
                                  "--json"])
    assert stats["points"] == small_field.n
    assert len(stats["local_maxima_points"]) == min(stats["local_maxima"], 50)
    # one smooth maximum: nothing away from the source
    assert stats["local_maxima"] == 0


def test_baseline_gradient_json(capsys):
    summary, err = _run_json(capsys, ["baseline", GRADIENT, "--trials", "5", "--json"])
    assert set(summary) >= {"trials", "successes", "success_rate", "mean_steps"}
    assert summary["trials"] == 5
    assert 0 <= summary["successes"] <= 5
    assert summary["success_rate"] == pytest.approx(summary["successes"] / 5)
    if summary["successes"]:
        assert 1 <= summary["mean_steps"] <= 1000  # the default --max-steps
    else:
        assert summary["mean_steps"] is None
    assert "trials of gradient" in err  # progress goes to stderr, not stdout


def test_baseline_rejects_zero_trials(capsys):
    rc = cli.main(["baseline", GRADIENT, "--trials", "0", "--json"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == "" and len(err.splitlines()) == 1


GEN_KNOBS = ["--extent", "20", "20", "4", "--source", "10", "10", "2", "--duration", "100",
             "--n-eddies", "1"]


def test_field_generate_writes_a_loadable_file(capsys, tmp_path):
    out = tmp_path / "tmp.npz"
    stats, _ = _run_json(capsys, ["field", "generate", "--out", str(out), *GEN_KNOBS, "--json"])
    fld = load_field(out)
    assert stats["out"] == str(out)
    assert stats["points"] == fld.n == 11 * 11 * 3  # 20 x 20 x 4 box at the default 2 m spacing
    np.testing.assert_allclose(fld.bounds(), [[0, 0, 0], [20, 20, 4]])
    assert fld.max_concentration == pytest.approx(1.0)
    # deterministic for the seed
    out2 = tmp_path / "again.npz"
    _run_json(capsys, ["field", "generate", "--out", str(out2), *GEN_KNOBS, "--json"])
    assert load_field(out2).digest == fld.digest


def test_field_generate_source_outside_box_is_an_error(capsys, tmp_path):
    out = tmp_path / "bad.npz"
    rc = cli.main(["field", "generate", "--out", str(out), "--extent", "20", "20", "4",
                   "--duration", "100", "--json"])  # default source (16, 50, 2) is outside
    stdout, err = capsys.readouterr()
    assert rc == 2 and stdout == "" and not out.exists()
    assert len([ln for ln in err.splitlines() if "error" in ln]) == 1


def test_field_plot_writes_a_png(capsys, tmp_path, small_field):
    path = save_field(small_field, tmp_path / "small.npz")
    out = tmp_path / "plots" / "field.png"
    rc = cli.main(["field", "plot", "--field", str(path), "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.parent.iterdir()) == ["field.png"]


def test_field_plot_rejects_unknown_figure_type(capsys, tmp_path, small_field):
    path = save_field(small_field, tmp_path / "small.npz")
    out = tmp_path / "field.txt"
    rc = cli.main(["field", "plot", "--field", str(path), "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.splitlines()) == 1 and not out.exists()


def test_bench_env_json(capsys, default_fld):
    res, _ = _run_json(capsys, ["bench", "env", "--agents", "64", "--steps", "50", "--repeats",
                                "1", "--json"])
    assert res["agent_steps_per_s"] > 0
    assert res["agents"] == 64 and res["steps"] == 50
    assert res["points"] == default_fld.n
    assert res["agent_steps_per_s"] == pytest.approx(64 * 50 / res["seconds"])


def test_bench_env_rejects_zero_repeats(capsys, small_field, tmp_path):
    path = save_field(small_field, tmp_path / "small.npz")
    try:
        rc = cli.main(["bench", "env", "--agents", "4", "--steps", "5", "--repeats", "0",
                       "--field", str(path), "--json"])
    except ValueError:
        rc = 1
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.splitlines()) == 1


def test_bench_online_json_reports_each_learner_and_seed_count(capsys):
    # small networks and 2 agents: what is tested is the counting, not the speed
    res, _ = _run_json(capsys, ["bench", "online", "--algorithms", REINFORCE, "--seeds", "1",
                                "2", "--max-steps", "20", "--agents", "2", "--set",
                                f"{REINFORCE}.hidden=16", "--json"])
    assert [(r["algorithm"], r["seeds"]) for r in res["results"]] == [(REINFORCE, 1),
                                                                      (REINFORCE, 2)]
    for r in res["results"]:
        assert r["agent_steps_per_s"] == pytest.approx(r["seeds"] * 2 * 20 / r["seconds"])
    assert res["matmul_gflops"] > 0 and res["small_matmul_gflops"] > 0


def test_version_is_printed_without_building_the_parser(capsys, monkeypatch):
    from mbmarl import __version__

    def unbuilt():
        raise AssertionError("--version built the whole parser")

    monkeypatch.setattr(cli, "build_parser", unbuilt)
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"mbmarl {__version__}"


def test_every_option_of_every_command_says_what_it_is():
    import argparse

    missing = []

    def walk(p, path):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, [*path, name])
            elif a.option_strings and not a.help and "-h" not in a.option_strings:
                missing.append(f"{' '.join(path)} {a.option_strings[-1]}")

    walk(cli.build_parser(), [])
    assert not missing, missing


HEAVY = ("jax", "optax", "numpy", "scipy", "rich")


def _heavy_after(code: str) -> list[str]:
    """The heavy modules loaded in a fresh interpreter once ``code`` ran."""
    import subprocess
    import sys

    code += f"\nimport sys\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1].replace("'", '"'))


def test_building_the_parser_imports_nothing_heavy():
    """``mbmarl --help`` and every ``mbmarl X --help`` in well under a second: the parser (every
    command's, every option's help) is built without JAX, optax or numpy; each command imports
    them when it runs."""
    assert _heavy_after("from mbmarl.cli import build_parser\nbuild_parser().format_help()") == []


def test_every_help_answers_without_importing_jax():
    """``--help`` of a command goes through the same entry as the command (signal handlers
    first), prints its usage and exits 0 without loading the library it would run."""
    commands = [[], ["run"], ["baseline"], ["evaluate"], ["collect"], ["offline"],
                ["field", "generate"], ["export", "onnx"], ["deploy", "simulate"],
                ["bench", "deploy"], ["reproduce"]]
    assert _heavy_after(
        "import contextlib, io\nfrom mbmarl import cli\n"
        f"for argv in {commands!r}:\n"
        "    with contextlib.redirect_stdout(io.StringIO()) as f:\n"
        "        assert cli.main([*argv, '--help']) == 0, argv\n"
        "    assert 'usage: mbmarl' in f.getvalue(), argv\n"
    ) == []


def test_what_the_parser_shows_is_the_registrys():
    """The light names and shortcuts the parser reads equal what the registry's records say."""
    from mbmarl.algos import registry
    from mbmarl.cli import run
    from mbmarl.envs.registry import ENV_NAMES
    from mbmarl.pipeline.searchers import searchers
    from mbmarl.support import names

    assert names.SEARCHERS == tuple(searchers())
    assert names.ENV_NAMES == ENV_NAMES
    shortcuts = {name: (f"{a.config_section}.{name}", getattr(a.config(), name))
                 for a in registry.algorithms() for name in a.shortcuts}
    assert run.SHORTCUTS == shortcuts
    assert run.run_flags() == run.parser_flags()
    parser = cli.build_parser()
    args = parser.parse_args(["run"])
    assert all(getattr(args, flag) is None for flag in run.run_flags())  # None: the config's
