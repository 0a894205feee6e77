"""The science study: its plan (the questions share the base cells and each condition changes
only its own option) and its report on made-up cells with known answers."""

from __future__ import annotations

import json

import numpy as np

from mbmarl import __version__, cli
from mbmarl.algos.registry import (
    BCQ,
    BEST_BEHAVIOR,
    GRADIENT,
    INFOTAXIS,
    MBMARL,
    RANDOM_SWITCH,
)
from mbmarl.reproduce import science
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.science_report import write_report
from mbmarl.reproduce.studies import plan


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def test_plan_shares_the_base_and_changes_one_option_per_condition():
    p = plan(SCALES["quick"], study="science")
    assert list(p) == list(science.EXPERIMENTS)
    base = p["selector"]["base"]
    assert len(base) == 10 and [c.seed for c in base] == list(range(10))
    assert base[0].config["algorithms"] == [MBMARL, RANDOM_SWITCH, BEST_BEHAVIOR, BCQ, GRADIENT]
    want = {"filter": {"offline.filter", "offline.score", "offline.filter_margin"},
            "noise": {"offline.noise_scale", "offline.noise_agreement"},
            "data": {"collect.episodes"}, "epochs": {"offline.epochs"},
            "fields": {"field", "offline.noise_scale", "offline.filter", "offline.score"},
            "robust": {"selector.switch_interval", "collect.episodes"}}
    ours = p["fields"]["robust @ default"]  # the preset's candidates start from the preset
    (fresh,) = p.pop("fresh").values()  # the preset on seeds it was neither chosen nor judged on
    assert [c.seed for c in fresh] == list(range(200, 210))
    assert all(c.config == ours[0].config for c in fresh)
    (second,) = p.pop("target").values()  # the preset at twice the seeds, a second look
    assert [c.seed for c in second] == list(range(20))
    assert {c.key for c in second[:10]} == {c.key for c in p["fields"]["robust @ default"]}
    unknown = p.pop("unknown-plume")  # searchers only, on seeds no choice was made on
    assert len(unknown) == 10 and {c.seed for cs in unknown.values() for c in cs} == set(
        range(300, 310))
    assert all(c.config[INFOTAXIS].get("model", "inferred") == "inferred"
               for label, cs in unknown.items() if label.startswith("withheld") for c in cs)
    info = [c for cells in p.pop(INFOTAXIS).values() for c in cells]  # trains nothing
    assert {tuple(c.config["algorithms"]) for c in info} == {(INFOTAXIS, GRADIENT)}
    assert {c.config["agents"] for c in info} == {1, 4} and len({c.key for c in info}) == 150
    for exp, conds in p.items():
        first = list(conds.values())[0]
        start = ours if exp == "robust" else base  # every other question from the base cells
        assert {c.key for c in first} == {c.key for c in start}
        ref = _flat(start[0].resolved())
        for cells in list(conds.values())[1:]:
            changed = {k for k, v in _flat(cells[0].resolved()).items() if ref[k] != v}
            assert changed and changed <= want[exp], (exp, changed)
            assert not {c.key for c in cells} & {c.key for c in start}


def _result(mbmarl, rand, seed):
    def algo(x):
        return {"agent_success_rate": x, "success_rate": min(1.0, 2 * x), "mean_steps": 100.0,
                "median_steps": 90.0, "revisit_fraction": 0.5, "survival": [1.0, 1.0 - x],
                "explore": {"epsilon": 0.05, "agent_success_rate": x + 0.1,
                            "success_rate": min(1.0, 2 * x + 0.1), "mean_steps": 80.0,
                            "median_steps": 70.0, "revisit_fraction": 0.2}}

    jitter = 0.01 * (seed % 3)
    return {"algorithms": {MBMARL: algo(mbmarl + jitter), RANDOM_SWITCH: algo(rand + jitter),
                           BEST_BEHAVIOR: algo(rand + jitter), GRADIENT: algo(0.3 + jitter)},
            "behaviors": {"bcq_success_rate": 0.1, "noise_agreement": [0.5, 0.6]}}


def test_report_answers_by_paired_tests_with_holm_on_per_agent_success(tmp_path):
    sc = SCALES["quick"]
    exps = plan(sc, only=["selector", "noise", "robust"], seeds=4, study="science")
    results = {}
    for conds in exps.values():
        for cond, cells in conds.items():
            for c in cells:
                # random switching clearly beats the selector; noise 0.1 clearly helps it
                boost = 0.3 if cond == "scale 0.1" else 0.0
                results[c.key] = _result(0.1, 0.4 + boost, c.seed)
    summary = write_report(exps, results, sc, tmp_path)
    doc = json.loads((tmp_path / "results.json").read_text())
    ans = {a["comparison"]: a["answer"] for a in doc["answers"]}
    assert ans["mbmarl vs random-switch (epsilon)"] == "random-switch beats mbmarl"
    assert ans["random-switch: scale 0.1 vs scale 1 (paper) (greedy)"].startswith(
        "scale 0.1 beats scale 1 (paper)")
    assert ans["random-switch: scale 0.3 vs scale 1 (paper) (greedy)"].startswith(
        "no difference shown")
    # against the baselines the answer also rules on the preset target (CIs apart)
    assert ans["robust: random-switch vs gradient (greedy)"] == (
        "random-switch beats gradient; 95 % CIs apart")
    assert ans["robust: mbmarl vs bcq (greedy)"].endswith("too few seeds for CIs")  # no BCQ
    row = doc["experiments"]["selector"]["base"]["algorithms"][MBMARL]
    assert row["agent_success_rate"]["n"] == 4
    np.testing.assert_allclose(row["explore"]["agent_success_rate"]["mean"],
                               row["agent_success_rate"]["mean"] + 0.1)
    report = (tmp_path / "report.md").read_text()
    assert "## noise" in report and "paired t-test" in report and "figures/noise.png" in report
    assert "Holm p" in report
    a = next(a for a in doc["answers"] if a["comparison"] == "mbmarl vs random-switch (epsilon)")
    assert a["test"] == "paired t" and a["p_holm"] is not None and a["losses"] == 4
    assert (tmp_path / "figures/selector.png").is_file()
    f = doc["experiments"]["selector"]["base"]["algorithms"][MBMARL]["survival"]
    want = 1 - np.mean([0.1 + 0.01 * (seed % 3) for seed in range(4)])  # _result's jitter
    assert f["mean"][0] == 1.0 and np.isclose(f["mean"][1], want)
    assert (tmp_path / "figures/selector-survival.png").is_file()
    assert "figures/selector-survival.png" in report
    assert summary["cells"] == len(results)


def test_unknown_plume_answers_its_planned_families(tmp_path):
    """results/unknown-plume/PLAN.md: D (withheld vs gradient ascent, same cells) and E
    (withheld vs given, same seeds), paired over seeds, Holm within each."""
    from mbmarl.algos.registry import INFOTAXIS

    sc = SCALES["quick"]
    exps = plan(sc, only=["unknown-plume"], seeds=4, study="science")
    assert {s for cs in exps["unknown-plume"].values() for s in (c.seed for c in cs)} == set(
        range(300, 304))  # seeds no choice of the searcher was made on
    results = {}
    for cond, cells in exps["unknown-plume"].items():
        for c in cells:
            jitter = 0.01 * (c.seed % 3)
            r = _result(0.0, 0.0, c.seed)
            mine = 0.9 if cond.startswith("withheld") else 0.92
            r["algorithms"] = {INFOTAXIS: r["algorithms"][MBMARL] | {
                "agent_success_rate": mine + jitter}, GRADIENT: r["algorithms"][GRADIENT]}
            results[c.key] = r
    write_report(exps, results, sc, tmp_path)
    doc = json.loads((tmp_path / "results.json").read_text())
    got = {a["comparison"]: a for a in doc["answers"]}
    d = got["default: withheld vs gradient (greedy)"]
    assert d["question"] == "unknown-plume (D)" and d["answer"] == (
        "withheld beats gradient; 95 % CIs apart")
    e = got["survey-c: withheld vs given (greedy)"]
    assert e["question"] == "unknown-plume (E)" and e["answer"] == "given beats withheld"
    # Holm over each family's 10 tests (5 fields x 2 protocols)
    assert sum(a["question"] == "unknown-plume (D)" for a in doc["answers"]) == 10
    assert sum(a["question"] == "unknown-plume (E)" for a in doc["answers"]) == 10


def test_unknown_study_and_another_studys_folder_are_refused(tmp_path, capsys):
    out = tmp_path / "x"
    assert cli.main(["reproduce", "--study", "bogus", "--out", str(out)]) == 2
    assert "unknown study" in capsys.readouterr().err and not out.exists()
    out.mkdir()
    (out / "reproduce.json").write_text(json.dumps(
        {"format": "mbmarl.reproduce", "version": __version__, "scale": "smoke", "study": "paper"}))
    assert cli.main(["reproduce", "--study", "science", "--out", str(out)]) == 2
    assert "study paper" in capsys.readouterr().err


def test_the_committed_study_cells_are_found_under_todays_keys():
    """An option added later must not orphan the committed results (``report.md`` is remade
    from them): every base cell of the study is still found under the key the code gives it."""
    from pathlib import Path

    cells = Path(__file__).resolve().parents[1] / "results" / "science" / "cells"
    base = plan(SCALES["quick"], study="science")["selector"]["base"]
    missing = [c.seed for c in base if not (cells / f"{c.key}.json").is_file()]
    assert not missing, f"no committed cell for seeds {missing} (a key changed)"
