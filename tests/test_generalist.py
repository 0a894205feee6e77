"""The generalist study's machinery (issue 22): a transfer cell evaluates a run's controllers in
other worlds on the starts a run there draws, the plan keeps off the tuning seeds, and the
report rules the planned families on known per-seed numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mbmarl.algos.registry import BELIEF_INPUT, GRADIENT, INFOTAXIS, RECURRENT
from mbmarl.reproduce import generalist_report as gr
from mbmarl.reproduce.cells import Cell, run_cell
from mbmarl.reproduce.scales import SCALES, config
from mbmarl.reproduce.studies import STUDIES
from mbmarl.support.errors import InputError


def test_a_transfer_cell_meets_the_starts_of_a_run_in_that_world(small_family, tmp_path):
    held = sorted((small_family / "heldout").glob("*.npz"))[0]
    worlds = {"held-out split": {"env": "plume-family", "field": str(small_family),
                                 "split": "heldout"},
              "one field": {"env": "plume", "field": str(held)}}
    smoke = SCALES["smoke"]
    cell = Cell("transfer", config(smoke, algorithms=[RECURRENT], env="plume-family",
                                   field=str(small_family), eval_trials=2), 3,
                {"worlds": worlds, "trials": 2})
    res = run_cell(cell, tmp_path / "cache", log=lambda *_: None)
    assert set(res["worlds"]) == set(worlds)
    for rows in res["worlds"].values():
        assert {RECURRENT, GRADIENT} <= set(rows) and rows[RECURRENT]["trials"] == 2
    there = run_cell(Cell("run", config(smoke, algorithms=[GRADIENT], field=str(held),
                                        eval_trials=2, online_episodes=1), 3, {}),
                     tmp_path / "cache", log=lambda *_: None)
    ours, theirs = res["worlds"]["one field"][GRADIENT], there["algorithms"][GRADIENT]
    for k in ("successes", "agent_success_rate", "mean_steps", "survival"):
        assert ours[k] == theirs[k], k


def test_the_plan_keeps_off_the_tuning_seeds():
    st = STUDIES["generalist"]
    plan = st.plan(SCALES["quick"])
    seeds = {c.seed for conds in plan.values() for cells in conds.values() for c in cells}
    assert seeds == set(range(400, 410))
    with pytest.raises(InputError, match="tune"):
        st.plan(SCALES["quick"], first_seed=388)
    kinds = {c.kind for cells in plan["learned"].values() for c in cells}
    assert kinds == {"transfer"}


def test_every_committed_cell_is_a_cell_of_the_plan():
    """A cell's file is named by a digest of its settings and the package version: a change
    of a default that the plan's cells resolve would orphan the study's committed cells."""
    plan = STUDIES["generalist"].plan(SCALES["quick"])
    keys = {c.key: c for conds in plan.values() for cells in conds.values() for c in cells}
    assert len(keys) == 150
    committed = sorted((Path(__file__).parents[1] / "results/generalist/cells").glob("*.json"))
    assert committed, "the study's cells are committed as they finish"
    for path in committed:
        assert path.stem in keys, f"{path.name} is no cell of the plan"
        # the plan now names the searcher these cells ran (amplitude = prior, the default
        # before issue 34), which the committed cells predate
        assert json.loads(path.read_text())["cell"] in keys[path.stem].written_as()


def _row(success, steps, explore_success=None):
    e = success if explore_success is None else explore_success
    return {"agent_success_rate": success, "success_rate": success,
            "first_censored_steps": steps, "survival": [1.0, 1 - success],
            "explore": {"agent_success_rate": e, "success_rate": e,
                        "first_censored_steps": steps}}


def test_the_report_rules_known_numbers():
    """belief-input above gradient on every seed, equal to infotaxis on average; recurrent
    below infotaxis on every seed."""
    rng = np.random.default_rng(0)
    table = {c: {} for c in gr.CONTROLLERS}
    for seed in range(10):
        noise = rng.normal(0, 0.01)
        for w in ("held-out 0", "held-out 1", "plume-b"):
            table[GRADIENT].setdefault(seed, {})[w] = _row(0.2 + noise, 800)
            table[INFOTAXIS].setdefault(seed, {})[w] = _row(0.6 + 0.05 * (-1) ** seed, 300)
            table[BELIEF_INPUT].setdefault(seed, {})[w] = _row(0.6 + noise, 250)
            table[RECURRENT].setdefault(seed, {})[w] = _row(0.1 + noise, 900)
    hyp = {(h["family"], h["id"], h["controller"], h["protocol"]): h for h in gr.hypotheses(table)}
    assert hyp["G", "vs-gradient", BELIEF_INPUT, "greedy"]["verdict"] == "reproduced"
    assert hyp["G", "vs-infotaxis", BELIEF_INPUT, "greedy"]["verdict"] in (
        "met", "not shown (mean below infotaxis's)")
    assert hyp["G", "vs-infotaxis", RECURRENT, "greedy"]["verdict"] == "not met (infotaxis higher)"
    assert hyp["G", "vs-gradient", RECURRENT, "greedy"]["verdict"] == "not reproduced"
    assert hyp["G", "steps-vs-infotaxis", BELIEF_INPUT, "greedy"]["verdict"] == "reproduced"
    assert hyp["I", "vs-gradient", BELIEF_INPUT, "epsilon"]["n"] == [10, 10]  # plume-b alone
    g = [h for h in hyp.values() if h["family"] == "G"]
    assert all(h["p_holm"] is None or h["p_holm"] >= h["p"] for h in g)
    # no infotaxis cells (a partial report): nothing is met, nothing decided
    partial = {**table, INFOTAXIS: {}}
    rows = {(h["family"], h["id"], h["controller"], h["protocol"]): h
            for h in gr.hypotheses(partial)}
    assert rows["G", "vs-infotaxis", BELIEF_INPUT, "greedy"]["verdict"] == "inconclusive"
    held = gr.per_seed(table, BELIEF_INPUT, "held-out", "agent_success_rate", False)
    assert len(held) == 10 and all(0.55 < v < 0.65 for v in held.values())


def test_the_report_writes_from_cells(tmp_path):
    """From the plan's cells (two seeds) with made-up results: tables, families, figures."""
    from mbmarl.algos.registry import MBMARL
    from mbmarl.reproduce.generalist import WORLDS

    st = STUDIES["generalist"]
    plan = st.plan(SCALES["smoke"], seeds=2)
    results = {}
    for conds in plan.values():
        for cond, cells in conds.items():
            for c in cells:
                if c.kind == "transfer":
                    algos = [RECURRENT, BELIEF_INPUT] if cond.startswith("memory") else [MBMARL]
                    results[c.key] = {"worlds": {w: {a: _row(0.3 + 0.1 * c.seed, 500)
                                                     for a in [*algos, GRADIENT]}
                                                 for w in WORLDS}}
                else:
                    results[c.key] = {"algorithms": {a: _row(0.2 + 0.05 * c.seed, 600)
                                                     for a in (INFOTAXIS, GRADIENT)}}
    some = next(iter(results.values()))  # a cell evaluated greedy only (epsilon 0)
    for rows in some.get("worlds", some.get("algorithms", {})).values():
        for row in (rows.values() if "agent_success_rate" not in rows else [rows]):
            row["explore"] = None
    summary = st.write_report(plan, results, SCALES["smoke"], tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "## held-out worlds" in text and "MBMARL (default field)" in text
    assert "## Reading the rows" in text
    assert (tmp_path / "figures" / "success.png").is_file()
    assert (tmp_path / "figures" / "survival-held-out.png").is_file()
    assert any(a.startswith("H (greedy)") for a in summary["answers"])


def test_the_training_world_rows_come_from_the_runs_own_evaluation():
    """Exploratory rows: the run's own evaluation per learner and the tail of its training
    successes; searcher cells and the gradient row of a transfer cell are not learners."""
    from mbmarl.algos.registry import MBMARL

    plan = STUDIES["generalist"].plan(SCALES["smoke"], seeds=2)
    results = {}
    for conds in plan.values():
        for cond, cells in conds.items():
            for c in cells:
                if c.kind != "transfer":
                    results[c.key] = {"algorithms": {INFOTAXIS: _row(0.9, 10)}}
                    continue
                algos = [RECURRENT, BELIEF_INPUT] if cond.startswith("memory") else [MBMARL]
                rows = {a: {**_row(0.25 if a == RECURRENT else 0.5, 100, 0.75),
                            "success_curve": [0.0] * 50 + [1.0, 0.0] * 50} for a in algos}
                results[c.key] = {"algorithms": {**rows, GRADIENT: _row(0.0, 1)}}
    home = gr.training_world(plan, results)
    assert set(home) == {RECURRENT, BELIEF_INPUT, gr.MB_FAMILY, gr.MB_DEFAULT}
    assert home[RECURRENT]["greedy"]["mean"] == 0.25 and home[RECURRENT]["greedy"]["n"] == 2
    assert home[gr.MB_DEFAULT]["epsilon"]["mean"] == 0.75
    assert home[BELIEF_INPUT]["training"]["mean"] == 0.5  # the last 100 of 150 only
    short = {k: {"algorithms": {a: {**r, "success_curve": [1.0] * 60}
                                for a, r in v["algorithms"].items()}}
             for k, v in results.items()}
    assert gr.training_world(plan, short)[RECURRENT]["training"]["n"] == 0  # too few episodes


def test_the_reports_caveat_on_the_clouds_holds():
    """The report's note on the other worlds: the irregular clouds' step and how many moves
    land where they left, against a lattice field of the family."""
    from mbmarl.algos.reach import landings
    from mbmarl.envs.registry import env_spec, make_env
    from mbmarl.reproduce.generalist import WORLDS

    stay = {}
    for w in ("cloud 0", "cloud 1", "survey-c", "held-out 0"):
        env = make_env(env_spec("plume", WORLDS[w]["field"], 1, 10))
        moves = landings(env)
        stay[w] = float((moves == np.arange(len(moves))[:, None]).mean())
        step = float(env.default_params().step_size)
        assert (1.55 <= round(step, 2) <= 1.75) if w != "held-out 0" else step == 2.0, (w, step)
    assert all(0.25 < stay[w] < 0.29 for w in ("cloud 0", "cloud 1", "survey-c")), stay
    assert 0.03 < stay["held-out 0"] < 0.05, stay
