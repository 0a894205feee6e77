"""Every script in examples/ runs as written, on tiny settings (the robot loop needs a
bundle: tests/test_deploy.py runs it)."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _main(name):
    return runpy.run_path(str(EXAMPLES / name))["main"]


def test_a_survey_in_ppm_at_utm_coordinates_is_searched_as_it_is(capsys):
    summary = _main("field_in_ppm.py")(["--searcher", "gradient", "--agents", "2",
                                        "--trials", "2", "--max-steps", "60"])
    assert summary["trials"] == 2 and 0 <= summary["agent_success_rate"] <= 1
    assert "gradient on survey_ppm.csv: found by some agent in" in capsys.readouterr().out


def test_the_sb3_example_trains(capsys):
    pytest.importorskip("stable_baselines3")
    import re

    rate = _main("train_sb3.py")(["--copies", "4", "--steps", "256", "--max-steps", "20"])
    out = capsys.readouterr().out
    episodes = int(re.search(r"over the last (\d+) episodes", out).group(1))
    # 256 steps over 4 copies of 20-step episodes: at least 3 ended in each copy, each counted
    assert episodes >= 12 and round(rate * episodes, 6) == round(rate * episodes)
    assert "PPO on grid: success rate" in out


def test_the_supersuit_example_trains_one_policy_for_the_team(capsys):
    pytest.importorskip("supersuit")
    rate = _main("train_supersuit.py")(["--agents", "2", "--copies", "2", "--steps", "128",
                                        "--max-steps", "10", "--episodes", "2"])
    assert rate in (0.0, 0.25, 0.5, 0.75, 1.0)  # 2 agents x 2 episodes, each found or not
    out = capsys.readouterr().out
    assert "PPO shared by 2 agents x 2 teams on grid (4 SB3 environments" in out
