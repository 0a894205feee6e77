"""The budget study's machinery: evaluations at checkpoints of one run (``eval_at``), BCQ epochs
of a fixed number of batches, time to the source with failures counted, the study's plan and
its bad input, and its report's hypotheses on hand-made cells with known answers."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

from mbmarl import cli
from mbmarl.algos.bcq import BCQConfig, init_bcq, make_bcq_trainer
from mbmarl.algos.registry import (
    BCQ,
    BEST_BEHAVIOR,
    GRADIENT,
    MAAC,
    MBMARL,
    RANDOM_SWITCH,
    REINFORCE,
)
from mbmarl.core.qlearn import Transition
from mbmarl.reporting import stats
from mbmarl.reproduce import budget, budget_report
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import plan
from mbmarl.support.errors import InputError

# REINFORCE learns online and needs no data set: the cheapest run with an online learner
TINY = ["--env", "grid", "--agents", "2", "--max-steps", "12", "--seeds", "1",
        "--online-episodes", "4", "--eval-trials", "3", "--set", "algorithms=[reinforce]",
        "--set", "chunk=2", "--set", "reinforce.hidden=8"]  # fmt: skip


def _run(tmp_path, name, *more):
    assert cli.main(["run", *TINY, "--runs-dir", str(tmp_path), "--name", name, *more]) == 0
    return tmp_path / name


def test_checkpoint_evaluations_do_not_disturb_the_run(tmp_path):
    """Evaluating at episode 2 draws from the evaluation stream only: the final evaluation and
    the online curve are those of the same run without it; the milestone has every protocol
    number, failures counted."""
    plain = _run(tmp_path, "plain")
    at = _run(tmp_path, "at", "--set", "eval_at=[2]")
    assert (plain / "metrics/eval.json").read_text() == (at / "metrics/eval.json").read_text()
    assert (plain / "metrics/online.jsonl").read_text() == (
        at / "metrics/online.jsonl").read_text()
    doc = json.loads((at / "metrics/milestones.json").read_text())
    assert doc["format"] == "mbmarl.milestones"
    (row,) = doc["milestones"][REINFORCE]["2"]
    assert row["trials"] == 3 and len(row["survival"]) == 21
    assert row["survival"][0] == 1.0 and row["survival"][-1] == pytest.approx(
        1 - row["agent_success_rate"])
    assert row["censored_steps"] <= 12 and row["first_censored_steps"] <= 12
    assert not (plain / "metrics/milestones.json").exists()


@pytest.mark.parametrize("at, why", [("[4]", "between 1 and online_episodes"),
                                     ("[2, 2]", "increasing"), ("[3]", "multiple of chunk"),
                                     ("[0]", "between 1")])
def test_bad_eval_at_is_one_line(at, why, tmp_path, capsys):
    assert cli.main(["run", *TINY, "--runs-dir", str(tmp_path), "--name", "x",
                     "--set", f"eval_at={at}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0], err
    assert list(tmp_path.iterdir()) == []


def _data(n):
    k = jax.random.split(jax.random.PRNGKey(n), 4)
    return Transition(obs=jax.random.normal(k[0], (n, 3)),
                      action=jax.random.randint(k[1], (n,), 0, 4),
                      reward=jax.random.normal(k[2], (n,)),
                      next_obs=jax.random.normal(k[3], (n, 3)),
                      terminal=np.zeros(n, bool))  # fmt: skip


def test_fixed_epoch_batches_give_the_same_updates_at_any_data_size():
    cfg = BCQConfig(hidden=(8,), batch_size=8)
    params = init_bcq(jax.random.PRNGKey(0), 3, 4, cfg)
    for n in (40, 400):  # 5 and 50 batches in one pass
        init, epoch = make_bcq_trainer(cfg, 20)
        qs, _ = epoch(init(params), _data(n), jax.random.PRNGKey(1))
        assert int(qs.updates) == 20
        init, epoch = make_bcq_trainer(cfg)  # the paper's epoch: one pass
        qs, _ = epoch(init(params), _data(n), jax.random.PRNGKey(1))
        assert int(qs.updates) == n // 8


def test_the_plan_uses_fresh_seeds_and_one_run_per_seed():
    p = plan(SCALES["quick"], None, None, "budget")
    (online,) = p["online"].values()
    assert [c.seed for c in online] == list(range(100, 110))
    assert online[0].config["online_episodes"] == 2000
    assert online[0].config["eval_at"] == [60, 250, 500, 1000]
    (maac,) = p[MAAC].values()
    assert maac[0].config["online_episodes"] == 1000
    assert [int(k.split()[0]) for k in p["collection"]] == [60, 250, 1000, 2000]
    assert len({c.key for cs in p["collection"].values() for c in cs}) == 40


@pytest.mark.parametrize("argv, why", [
    (["--study", "nope"], "unknown study"),
    (["--study", "budget", "--budgets", "60,50"], "increasing"),
    (["--study", "budget", "--budgets", "60,x"], "comma-separated whole numbers"),
    (["--study", "budget", "--budgets", "0,60"], ">= 1"),
    (["--study", "budget", "--scale", "quick", "--budgets", "60,255"], "multiple of the chunk"),
    (["--study", "budget", "--first-seed", "15"], "were used to tune"),
    (["--budgets", "60,250"], "--budgets is for --study budget"),
])  # fmt: skip
def test_bad_budget_requests_are_one_line(argv, why, tmp_path, capsys):
    out = tmp_path / "b"
    assert cli.main(["reproduce", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0], err
    assert not out.exists()


# ---- the report on hand-made cells -------------------------------------------------------------


def _algo(success, curve=None, milestones=None):
    row = {"trials": 10, "successes": 5, "success_rate": success, "agent_success_rate": success,
           "mean_steps": 10.0, "first_censored_steps": 20.0, "survival": [1.0, 0.5],
           "explore": {"agent_success_rate": success / 2, "success_rate": success / 2},
           "curve": curve or [0.0] * 10}
    if milestones:
        row["milestones"] = {str(k): {**row, "agent_success_rate": v,
                                      "explore": {"agent_success_rate": v / 2}}
                             for k, v in milestones.items()}
    return row


def test_the_report_rules_the_planned_hypotheses_with_paired_tests_and_holm(tmp_path):
    scale = SCALES["smoke"]
    seeds = [100, 101, 102, 103]
    mb = [0.5, 0.6, 0.7, 0.9]
    rnd = [0.4, 0.4, 0.6, 0.7]
    early = [0.1, 0.3, 0.2, 0.5]
    cfg = {"online_episodes": 10, "max_steps": 30}
    online = [Cell("run", cfg, s) for s in seeds]
    results = {c.key: {"algorithms": {
        MBMARL: _algo(mb[i], milestones={2: early[i]}),
        RANDOM_SWITCH: _algo(rnd[i]), BEST_BEHAVIOR: _algo(0.1), BCQ: _algo(0.2),
        GRADIENT: _algo(mb[i] - 0.1)}} for i, c in enumerate(online)}
    experiments = {"online": {"10 episodes": online}}
    doc = budget_report.write_report(experiments, results, scale, tmp_path)
    assert doc["cells"] == 4
    hyp = {(h["id"], h["protocol"]): h
           for h in json.loads((tmp_path / "results.json").read_text())["hypotheses"]}
    a1 = hyp[("A1", "greedy")]
    assert a1["p"] == pytest.approx(stats.paired(mb, rnd)["p"])
    assert a1["test"] == "paired t"
    a6 = hyp[("A6", "greedy")]
    want = stats.trend([math.log10(2), 1.0], [early, mb])
    assert a6["slope"] == pytest.approx(want["slope"]) and a6["p"] == pytest.approx(want["p"])
    fam = [h for h in hyp.values() if h["family"] == "A"]
    holm = stats.holm([h["p"] for h in fam])
    assert sorted(h["p_holm"] for h in fam if h["p_holm"] is not None) == pytest.approx(
        sorted(q for q in holm if q is not None))
    assert ("A5", "greedy") not in hyp  # no MAAC cells: the hypothesis is not made up
    report = (tmp_path / "report.md").read_text()
    assert "PLAN.md" in report and "Holm p" in report
    assert (tmp_path / "figures" / "budget.png").stat().st_size > 0


def test_censored_steps_are_derived_for_cells_made_before_them():
    from mbmarl.reproduce.paper_report import with_censored

    g = {"trials": 4, "successes": 1, "mean_steps": 10.0}
    assert with_censored(g, 100)["first_censored_steps"] == pytest.approx((10 + 300) / 4)
    assert with_censored({**g, "first_censored_steps": 7.0}, 100)["first_censored_steps"] == 7.0
    assert with_censored({"trials": 4, "successes": 0, "mean_steps": None},
                         50)["first_censored_steps"] == 50.0


def test_budget_seed_rules():
    with pytest.raises(Exception, match="were used"):
        budget.check_seeds([19, 20])
    budget.check_seeds([20, 21])


def test_a_partial_report_pairs_only_the_seeds_both_sides_have(tmp_path):
    """MAAC finished for two of three seeds: A5 pairs those two; the verdicts say partial."""
    scale = SCALES["smoke"]
    cfg = {"online_episodes": 10, "max_steps": 30}
    online = [Cell("run", cfg, s) for s in (100, 101, 102)]
    maac = [Cell("run", {**cfg, "algorithms": [MAAC]}, s) for s in (100, 102)]
    mb = {100: 0.5, 101: 0.9, 102: 0.7}
    results = {c.key: {"algorithms": {MBMARL: _algo(mb[c.seed]), BCQ: _algo(0.1)}}
               for c in online}
    results |= {c.key: {"algorithms": {MAAC: _algo(0.2 + 0.01 * c.seed)}} for c in maac}
    experiments = {"online": {"10 episodes": online}, MAAC: {"10 episodes": maac}}
    budget_report.write_report(experiments, results, scale, tmp_path, missing=["101: maac"])
    doc = json.loads((tmp_path / "results.json").read_text())
    a5 = next(h for h in doc["hypotheses"] if h["id"] == "A5" and h["protocol"] == "greedy")
    assert a5["seeds"] == [100, 102]
    assert a5["p"] == pytest.approx(stats.paired([0.5, 0.7], [1.2, 1.22])["p"])
    assert all(h["verdict"].endswith("(partial)") for h in doc["hypotheses"])
    assert doc["missing_cells"] == ["101: maac"]
    assert "Partial report" in (tmp_path / "report.md").read_text()


def test_report_only_is_for_the_budget_study_and_needs_a_folder(tmp_path, capsys):
    assert cli.main(["reproduce", "--report-only", "--out", str(tmp_path / "x")]) == 2
    assert "--report-only is for --study budget" in capsys.readouterr().err
    assert cli.main(["reproduce", "--study", "budget", "--report-only", "--out",
                     str(tmp_path / "x")]) == 2
    assert "no reproduction folder" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_paper_budget_plan_is_the_whole_pipeline_on_fresh_seeds():
    """Every cell holds every controller at 2000 collection and 2000 online episodes; fig4b and
    table_ga are fig5's 4-agent cells (one run settles C2, C8 and part of C4, C5); the seeds
    of other studies are refused."""
    from mbmarl.reproduce import paper_budget

    exps = plan(SCALES["paper"], study="paper-budget")
    keys = {c.key for conds in exps.values() for cs in conds.values() for c in cs}
    assert len(keys) == 30
    assert {c.key for c in exps["fig4b"]["n=4"]} == {c.key for c in exps["fig5"]["n=4"]} == {
        c.key for c in exps["table_ga"]["n=4"]}
    cell = exps["fig5"]["n=6"][0]
    assert cell.seed == 600 and cell.config["agents"] == 6
    assert cell.config["online_episodes"] == 2000 and cell.config["collect"]["episodes"] == 2000
    assert set(cell.config["algorithms"]) == set(paper_budget.CONTROLLERS)
    for bad in (105, 612, 705):
        with pytest.raises(InputError, match="other studies"):
            paper_budget.check_seeds([600, bad])
