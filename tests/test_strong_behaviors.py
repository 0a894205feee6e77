"""The strong-behaviors study's machinery (issue 35): its plan (three cells per seed and world
with the plan's algorithms and candidates, 90 cells in stage 1 and 240 in stage 2, seeds
610-619 only) and its report on known per-seed numbers (no cell is trained here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sp

from mbmarl.algos.candidates import BEHAVIORS
from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MBMARL, RANDOM_SWITCH
from mbmarl.pipeline import RunConfig
from mbmarl.reproduce import paper_budget
from mbmarl.reproduce import strong_behaviors as sb
from mbmarl.reproduce import strong_behaviors_report as sr
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import STUDIES
from mbmarl.support.errors import InputError

ROOT = Path(__file__).parents[1]
STUDY = STUDIES["strong-behaviors"]
SEEDS = range(610, 620)
ARMS = {  # PLAN.md: (algorithms, selector.behaviors; None: the paper's default)
    "strong": ({MBMARL, RANDOM_SWITCH, GRADIENT, INFOTAXIS}, [GRADIENT, INFOTAXIS]),
    "strong+bcq": ({MBMARL, RANDOM_SWITCH}, [BEHAVIORS, GRADIENT, INFOTAXIS]),
    "paper": ({MBMARL, RANDOM_SWITCH}, None),
}


@pytest.fixture(scope="module")
def quick_plan():
    return STUDY.plan(SCALES["quick"])


def test_the_plan_is_three_cells_per_seed_and_world(quick_plan):
    assert set(quick_plan) == {"stage1", "stage2"}
    sizes = {e: sum(len(cs) for cs in conds.values()) for e, conds in quick_plan.items()}
    assert sizes == {"stage1": 90, "stage2": 240}
    keys = {c.key for conds in quick_plan.values() for cs in conds.values() for c in cs}
    assert len(keys) == 330  # no two cells alike
    worlds = {"stage1": ["default field", "plume-b", "survey-c"],
              "stage2": [f"held-out {i}" for i in range(8)]}
    for exp, conds in quick_plan.items():
        by = {}
        for cond, cells in conds.items():
            arm, world = sb.parse_condition(cond)
            assert [c.seed for c in cells] == list(SEEDS)
            for c in cells:
                by.setdefault((world, c.seed), {})[arm] = c
        assert sorted({w for w, _ in by}) == sorted(worlds[exp])
        for (world, _), arms in by.items():
            assert set(arms) == set(ARMS)  # exactly the three cells
            shared = set()
            for arm, c in arms.items():
                algos, picks = ARMS[arm]
                cfg = c.config
                assert set(cfg["algorithms"]) == algos and len(cfg["algorithms"]) == len(algos)
                assert cfg["selector"].get("behaviors") == picks
                assert (cfg["agents"], cfg["comm"]["loss"]) == (4, 0.5)
                assert cfg["selector"]["switch_interval"] == 10
                assert (cfg["online_episodes"], cfg["eval_trials"]) == (100, 30)
                assert cfg["eval_epsilon"] == 0.05
                assert cfg["collect"] == {"episodes": 60} and cfg["offline"] == {"behaviors": 3}
                assert cfg.get("max_steps") is None  # 1000, the default
                if world == "default field":
                    assert "field" not in cfg
                else:
                    assert (ROOT / cfg["field"]).is_file()
                # what decides the data, the behaviors and the starts: one per seed and world
                shared.add(repr([cfg.get(k) for k in ("env", "field", "agents", "comm",
                                                      "collect", "offline")]))
            assert len(shared) == 1


def test_a_cell_resolves_to_the_plans_settings(quick_plan):
    cell = quick_plan["stage1"]["strong @ plume-b"][0]
    cfg = RunConfig.from_dict({**cell.config, "name": "x", "seed": cell.seed})
    cfg.validate()
    r = cell.resolved()
    assert r["max_steps"] == 1000 and r["seed"] == 610
    sel = r["selector"]
    assert (sel["hidden"], sel["lr"], sel["gamma"]) == ((256,), 1e-3, 0.95)  # paper preset
    assert sel["behaviors"] == (GRADIENT, INFOTAXIS)
    assert INFOTAXIS in r  # the candidates' own section counts in the key
    assert r[INFOTAXIS]["model"] == "inferred"
    paper = quick_plan["stage1"]["paper @ plume-b"][0].resolved()
    assert INFOTAXIS not in paper and "behaviors" not in paper["selector"]


def test_only_stage1_plans_stage1():
    plan = STUDY.plan(SCALES["quick"], only=["stage1"])
    assert list(plan) == ["stage1"] and len(plan["stage1"]) == 9


def test_seeds_outside_the_reservation_are_refused_with_one_line():
    assert all(any(s in r for r in paper_budget.TAKEN) for s in SEEDS)  # held for this plan
    assert STUDY.seed_list(SCALES["quick"]) == list(SEEDS)
    for first, count in ((600, 1), (500, 2), (0, 1), (620, 1), (615, 6), (700, 1)):
        with pytest.raises(InputError) as got:
            STUDY.plan(SCALES["quick"], seeds=count, first_seed=first)
        assert "\n" not in str(got.value) and "610-619" in str(got.value)
    STUDY.plan(SCALES["smoke"], seeds=3, first_seed=617)  # inside: fine


def _row(success, steps, epsilon_success=None):
    e = success if epsilon_success is None else epsilon_success
    row = {"agent_success_rate": success, "success_rate": min(1.0, success + 0.1),
           "first_censored_steps": steps, "survival": list(np.linspace(1, 1 - success, 21))}
    return {**row, "explore": {**row, "agent_success_rate": e, "epsilon": 0.05}}


def _table(worlds, levels, seeds=SEEDS, seed=0):
    """``levels[controller] = (success, steps)`` in every world, small noise per seed; an
    entry ``(success, steps, "tie")`` gets noise of alternating sign around its level."""
    rng = np.random.default_rng(seed)
    table = {c: {} for c in sr.CONTROLLERS}
    for w in worlds:
        for i, s in enumerate(seeds):
            for c, lv in levels.items():
                if len(lv) == 3:
                    n = 0.03 * (-1) ** i * (1 + i % 3)
                else:
                    n = rng.normal(0, 0.004)
                table[c].setdefault(w, {})[s] = _row(lv[0] + n, lv[1] + 300 * n)
    return table


def test_the_report_rules_known_numbers():
    """MBMARL-S clearly better than RS-S and than every candidate alone; MBMARL-SB a tie with
    RS-SB and 0.1 below the best candidate: R, T and N say so after Holm."""
    worlds = list(sb.STAGE1)
    table = _table(worlds, {sr.MB_S: (0.9, 100), sr.RS_S: (0.6, 400), sr.GA: (0.5, 500),
                            sr.IT: (0.85, 200), sr.MB_SB: (0.75, 400, "tie"),
                            sr.RS_SB: (0.75, 400), sr.MB_P: (0.05, 990), sr.RS_P: (0.05, 990)})
    hyp = sr.hypotheses(table, worlds, "S")
    greedy = [h for h in hyp if h["protocol"] == "greedy"]
    sizes = {f: sum(h["family"] == f"{f}-S" for h in greedy) for f in sr.FAMILIES}
    assert sizes == {"N": 6, "T": 12, "R": 12}
    assert all(h["p_holm"] >= h["p"] for h in hyp)

    def one(family, arm, world, outcome, b=None, proto="greedy"):
        (h,) = [h for h in hyp if h["family"] == f"{family}-S" and h["arm"] == arm
                and h["world"] == world and h["outcome"] == outcome and h["protocol"] == proto
                and (b is None or h["b_name"] == b)]
        return h

    for w in worlds:
        r = one("R", "S", w, "success")
        assert r["verdict"] == f"{sr.MB_S} higher success than {sr.RS_S}", r
        assert one("R", "S", w, "steps")["verdict"] == f"{sr.MB_S} fewer steps than {sr.RS_S}"
        assert one("R", "SB", w, "success")["verdict"] == sr.NO_DIFFERENCE
        assert one("R", "SB", w, "steps")["verdict"] == sr.NO_DIFFERENCE
        for c in sr.CANDIDATES:
            assert one("T", "S", w, "steps", c)["verdict"] == f"{sr.MB_S} fewer steps than {c}"
        n_s, n_sb = one("N", "S", w, "success"), one("N", "SB", w, "success")
        assert n_s["verdict"] == f"{sr.MB_S} non-inferior to {sr.IT} (margin 0.05)"
        assert n_sb["verdict"].startswith(sr.NO_DIFFERENCE)
        eps = one("R", "S", w, "success", proto="epsilon")
        assert eps["verdict"].endswith("(exploratory)") and not eps["planned"]
    target = sr.steps_target(hyp, worlds)
    assert target["S"]["met"] and not target["SB"]["met"]
    assert target["S"]["worlds_below_every_candidate"] == worlds


def test_the_non_inferiority_test_is_one_sided_the_right_way():
    rng = np.random.default_rng(1)
    best = {s: 0.8 + rng.normal(0, 0.02) for s in SEEDS}

    def p(shift):
        a = {s: v + shift + rng.normal(0, 0.01) for s, v in best.items()}
        return sr.non_inferior(a, best, sr.MARGIN, "x")["p"]

    assert p(0.0) < 0.001  # as good as the best: non-inferior
    assert p(+0.1) < 0.001  # better: non-inferior too (one-sided, not a two-sided test)
    assert p(-0.1) > 0.99  # 0.1 below: H0 stands
    assert 0.05 < p(-0.05) < 0.95  # at the margin: undecided
    a = {s: v - 0.02 + rng.normal(0, 0.01) for s, v in best.items()}
    d = np.array([a[s] - best[s] for s in SEEDS]) + sr.MARGIN
    two = sp.ttest_1samp(d, 0.0).pvalue
    assert sr.non_inferior(a, best, sr.MARGIN, "x")["p"] == pytest.approx(two / 2)
    # the best single candidate is the one with the higher mean on the same seeds
    table = _table(["w"], {sr.GA: (0.7, 100), sr.IT: (0.6, 100)})
    assert sr.best_candidate(table, "w", False)["name"] == sr.GA
    del table[sr.GA]["w"][610]
    assert sr.best_candidate(table, "w", False)["seeds"] == list(range(611, 620))


def _results(plan, success=None):
    out = {}
    for conds in plan.values():
        for cells in conds.values():
            for c in cells:
                out[c.key] = {"algorithms": {
                    a: _row((success or {}).get(a, 0.5) + 0.01 * (c.seed - 610), 300)
                    for a in c.config["algorithms"]}}
    return out


def test_the_report_writes_from_cells(tmp_path):
    """From the plan's cells (smoke, two seeds) with made-up results: stage 1 alone is final
    (stage 2 not in the report); a missing cell makes a partial report that says so on top."""
    smoke = SCALES["smoke"]
    plan = STUDY.plan(smoke, only=["stage1"], seeds=2)
    results = _results(plan)
    summary = STUDY.write_report(plan, results, smoke, tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "Partial report" not in text and not summary["partial"]
    assert "stage1 (family S): 9 of 9 planned cells, complete" in text
    assert "stage2 (family H): 0 of 24 planned cells, not in this report" in text
    assert "| MBMARL (paper) | survey-c |" in text and "Family N-S, greedy" in text
    assert (tmp_path / "figures" / "survival-stage1.png").is_file()
    assert len(summary["answers"]) == 6 + 12 + 12
    # a stage with a missing cell (a report-only run on the cells finished so far)
    gone = plan["stage1"]["strong @ plume-b"][0]
    done = {"stage1": {k: [c for c in cs if c is not gone]
                       for k, cs in plan["stage1"].items()}}
    part = tmp_path / "part"
    part.mkdir()
    summary = STUDY.write_report(done, {k: v for k, v in results.items() if k != gone.key},
                                 smoke, part, missing=["610: 4 online, 4 collection episodes"])
    text = (part / "report.md").read_text()
    assert text.splitlines()[2].startswith("**Partial report**")
    assert summary["partial"] and all(a.endswith(")") and "(partial)" in a
                                      for a in summary["answers"])
