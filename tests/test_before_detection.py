"""The before-detection study's machinery (issue 34): its plan (the plan's seeds only, two cells
per world on the same starts, every cell a valid run on a committed field) and its report on
known per-seed numbers (a clear gain is ruled after Holm, the non-inferiority family's
direction)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.pipeline import RunConfig
from mbmarl.reproduce import before_detection as bd
from mbmarl.reproduce import before_detection_report as br
from mbmarl.reproduce.report_kit import STEPS_VS_GRADIENT_EPS
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import STUDIES
from mbmarl.support.errors import InputError

ROOT = Path(__file__).parents[1]


def _row(success, steps):
    row = {"agent_success_rate": success, "success_rate": min(1.0, success + 0.1),
           "first_censored_steps": steps, "mean_steps": steps}
    return {**row, "explore": dict(row)}


def test_the_plan_is_two_cells_per_world_on_the_plans_seeds():
    st = STUDIES["before-detection"]
    plan = st.plan(SCALES["quick"])
    cells = [c for conds in plan.values() for cs in conds.values() for c in cs]
    assert {c.seed for c in cells} == set(range(800, 810))
    assert len({c.key for c in cells}) == len(cells) == 10 * 2 * len(bd.WORLDS) == 380
    for bad in (5, 500, 811):
        with pytest.raises(InputError, match="800-809"):
            st.plan(SCALES["quick"], first_seed=bad)
    idle, plain = plan["searchers"]["new held-out 3"][0], plan["default"]["new held-out 3"][0]
    assert idle.config[INFOTAXIS] == {"before_detection": "idle-cast"}
    assert INFOTAXIS not in plain.config and idle.seed == plain.seed
    for c in (idle, plain, plan["default"]["default field"][0]):
        RunConfig.from_dict({**c.config, "name": "x"}).validate()
        if "field" in c.config:
            assert (ROOT / c.config["field"]).is_file()  # the committed family


def _results(plan, idle, default, steps_idle=100.0, steps_default=400.0):
    """Finished cells: idle-cast's success ``idle(seed, world)``, the default's likewise."""
    out = {}
    for world, cells in plan["searchers"].items():
        for c in cells:
            out[c.key] = {"algorithms": {INFOTAXIS: _row(idle(c.seed, world), steps_idle),
                                         GRADIENT: _row(0.5, 300.0 + c.seed % 3)}}
    for world, cells in plan["default"].items():
        for c in cells:
            out[c.key] = {"algorithms": {INFOTAXIS: _row(default(c.seed, world),
                                                         steps_default + c.seed % 5)}}
    return out


def test_the_report_rules_a_clear_gain_and_no_harm(tmp_path):
    plan = STUDIES["before-detection"].plan(SCALES["quick"])
    res = _results(plan, lambda s, w: 0.95 + 0.005 * (s % 3), lambda s, w: 0.5 + 0.01 * (s % 4))
    summary = br.write_report(plan, res, SCALES["quick"], tmp_path)
    got = {(v["family"], v["id"], v["protocol"]): v["verdict"] for v in summary["verdicts"]}
    assert got[("P", "success-vs-default", "greedy")] == "reproduced"
    assert got[("P", "steps-vs-default", "greedy")] == "reproduced"  # idle-cast's lower
    assert got[("P", STEPS_VS_GRADIENT_EPS, "greedy")] == "reproduced"
    assert all(got[("N", f"not-worse-{w}", "greedy")] == "not worse by 0.05 (shown)"
               for w in bd.NO_HARM)
    report = (tmp_path / "report.md").read_text()
    assert "held-out 2 (tuned on)" in report and "held-out 0 (tuned on)" not in report


def test_a_loss_beyond_the_margin_is_not_called_no_harm(tmp_path):
    plan = STUDIES["before-detection"].plan(SCALES["quick"])
    res = _results(plan, lambda s, w: 0.80 + 0.01 * (s % 3), lambda s, w: 0.95)
    summary = br.write_report(plan, res, SCALES["quick"], tmp_path)
    got = {(v["family"], v["id"]): v["verdict"] for v in summary["verdicts"]}
    assert all(got[("N", f"not-worse-{w}")] == "not shown" for w in bd.NO_HARM)
