"""The any-field study's machinery (issue 34): its plan (fresh seeds, every world and scaled
copy, cells that are valid runs) and its report on known per-seed numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.pipeline import RunConfig
from mbmarl.reproduce import any_field as af
from mbmarl.reproduce import any_field_report as ar
from mbmarl.reproduce.report_kit import STEPS_VS_GRADIENT_EPS
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import STUDIES
from mbmarl.support.errors import InputError

ROOT = Path(__file__).parents[1]


def _row(success, steps):
    row = {"agent_success_rate": success, "success_rate": min(1.0, success + 0.1),
           "first_censored_steps": steps, "agent_steps_failures_at_limit": steps,
           "mean_steps": steps}
    return {**row, "explore": dict(row)}


def test_the_plan_is_every_world_and_copy_on_fresh_seeds():
    st = STUDIES["any-field"]
    plan = st.plan(SCALES["quick"])
    cells = [c for conds in plan.values() for cs in conds.values() for c in cs]
    assert {c.seed for c in cells} == set(range(500, 510))
    assert len({c.key for c in cells}) == len(cells) == 10 * (22 + 44 + 22 + 22)
    with pytest.raises(InputError, match="tuning seeds"):
        st.plan(SCALES["quick"], first_seed=5)
    for c in (plan["oracle"]["new held-out 3"][0], plan["scaled"]["cloud 1 x1000"][0]):
        cfg = RunConfig.from_dict({**c.config, "name": "x"})
        cfg.validate()
        assert (ROOT / c.config["field"]).is_file()  # the committed fields
    assert plan["today"]["plume-b"][0].config[INFOTAXIS] == {"amplitude": "prior"}
    assert len(af.HELD_OUT) == 18


def test_the_report_rules_known_numbers(tmp_path):
    """The searcher faster than gradient ascent on every seed, as successful in every unit;
    the oracle no better: the families say so; a world below 0.95 misses its target."""
    rng = np.random.default_rng(0)
    table = {c: {} for c in ar.CONTROLLERS}
    for w in af.WORLDS:
        for seed in range(500, 510):
            n = rng.normal(0, 0.005)
            low = 0.9 if w == "cloud 1" else 0.98
            table[ar.SEARCHER].setdefault(w, {})[seed] = _row(low + n, 100 + 10 * n)
            table[ar.GRADIENT_ASCENT].setdefault(w, {})[seed] = _row(0.5 + n, 300 + 20 * n)
            table[ar.TODAY].setdefault(w, {})[seed] = _row(0.7 + n, 200 + 20 * n)
            table[ar.ORACLE].setdefault(w, {})[seed] = _row(low - n, 100)
            for tag in af.SCALES:
                table[ar.SEARCHER].setdefault(af.scaled_name(w, tag), {})[seed] = _row(
                    low + n, 100)
    hyp = {(h["family"], h["id"], h["protocol"]): h for h in ar.hypotheses(table)}
    assert hyp["A", STEPS_VS_GRADIENT_EPS, "greedy"]["verdict"] == "reproduced"
    assert hyp["A", f"success-vs-{GRADIENT}", "epsilon"]["verdict"] == "reproduced"
    assert hyp["B", "success-vs-today", "greedy"]["verdict"] == "reproduced"
    assert hyp["C", "scale-x1000", "greedy"]["verdict"] == "inconclusive"
    assert hyp["C", "scale-x1000", "greedy"]["n"] == [10, 10]
    assert hyp["D", "success-vs-oracle", "greedy"]["verdict"] == "inconclusive"
    worlds = ar.world_table(table)
    met = {(t["world"], t["protocol"]): t["met"] for t in ar.targets(worlds)}
    assert met["cloud 1", "greedy"] is False and met["held-out 0", "greedy"] is True
    assert met["survey-c x0.001", "epsilon"] is True
    # a partial table (one seed lacks a world) pairs only the seeds that have them all
    del table[ar.SEARCHER]["plume-b"][503]
    part = {(h["family"], h["id"], h["protocol"]): h for h in ar.hypotheses(table)}
    assert part["D", "success-vs-oracle", "greedy"]["n"] == [9, 9]


def test_the_report_writes_from_cells(tmp_path):
    st = STUDIES["any-field"]
    plan = st.plan(SCALES["smoke"])
    results = {}
    for exp, conds in plan.items():
        for cs in conds.values():
            for c in cs:
                algos = [INFOTAXIS, GRADIENT] if exp in ("searchers", "scaled") else [INFOTAXIS]
                results[c.key] = {"algorithms": {a: _row(0.97, 120) for a in algos}}
    missing = ["one"]
    summary = st.write_report(plan, results, SCALES["smoke"], tmp_path, missing=missing)
    text = (tmp_path / "report.md").read_text()
    assert "Partial report" in text and f"| {ar.SEARCHER} | new held-out 7 |" in text
    assert len(summary["verdicts"]) == 14
