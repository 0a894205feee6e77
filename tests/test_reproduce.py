"""mbmarl reproduce at smoke scale: report and claims, resume after kill -9 to the identical
results.json, Ray gives what local gives, bad requests are one line before any work.

The experiment used is fig10 (two cells, one agent: the cheapest to compile); every experiment's
cell plan is checked without running it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from mbmarl import cli
from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.experiments import EXPERIMENTS, SCALES, plan
from mbmarl.reproduce.report import claims, combine, welch

ONLY = ["--scale", "smoke", "--only", "fig10"]  # as the smoke_fig10 fixture ran it


@pytest.fixture(scope="module")
def uninterrupted(smoke_fig10):
    return smoke_fig10


def test_report_rules_on_the_claims_and_keeps_every_cell(uninterrupted):
    res = json.loads((uninterrupted / "results.json").read_text())
    assert set(res["experiments"]) == {"fig10"}
    assert set(res["experiments"]["fig10"]) == {"blue", "green"}
    algos = res["experiments"]["fig10"]["blue"]["algorithms"]
    assert set(algos) == {"mbmarl", "bcq"}
    assert algos["mbmarl"]["success_rate"]["n"] == 1
    assert [c["id"] for c in res["claims"]] == ["C10"]
    assert res["claims"][0]["verdict"] == "inconclusive"  # one seed decides nothing
    assert len(list((uninterrupted / "cells").glob("*.json"))) == 2
    report = (uninterrupted / "report.md").read_text()
    assert "| C10 |" in report and "fig9" in report and "Welch" in report


def test_killed_run_resumes_to_the_identical_results(uninterrupted, tmp_path):
    out = tmp_path / "b"
    cmd = [sys.executable, "-m", "mbmarl.cli", "reproduce", *ONLY, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "JAX_PLATFORMS": "cpu"})
    deadline = time.time() + 300
    while time.time() < deadline and not list((out / "cells").glob("*.json")):
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(list((out / "cells").glob("*.json"))) == 1  # the finished cell survived
    assert not (out / "results.json").exists()
    assert cli.main(["reproduce", *ONLY, "--out", str(out), "--json"]) == 0
    a = json.loads((uninterrupted / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert a == b


def test_every_experiment_plans_its_cells_and_shares_identical_ones():
    sc = SCALES["smoke"]
    p = plan(sc)
    assert set(p) == set(EXPERIMENTS)
    keys = {e: {c.key for cs in conds.values() for c in cs} for e, conds in p.items()}
    assert keys["fig4a"] <= keys["fig5"]  # Fig. 4(a)/(b) read the 4-agent Fig. 5 cells
    assert len(p["fig7c"]) == 9 and len(p["fig5"]) == 3
    quick = plan(SCALES["quick"], ["fig6"])
    assert all(len(cs) >= 5 for cs in quick["fig6"].values())
    assert all(len(cs) >= 10 for cs in plan(SCALES["paper"], ["fig6"])["fig6"].values())


def test_a_cell_key_changes_with_any_setting_and_not_with_spelling():
    a = Cell("run", {"agents": 4, "comm": {"loss": 0.5}}, 0)
    assert a.key == Cell("run", {"comm": {"loss": 0.5}}, 0).key  # 4 agents is the default
    assert a.key != Cell("run", {"agents": 4, "comm": {"loss": 0.2}}, 0).key
    assert a.key != Cell("run", {"agents": 4}, 1).key
    # an algorithm's section matters to the cells that run it, and only to those
    bcq = {"algorithms": [BCQ]}
    assert Cell("run", bcq, 0).key == Cell("run", {**bcq, MAAC: {"actor_lr": 0.1}}, 0).key
    assert Cell("run", bcq, 0).key != Cell("run", {**bcq, "offline": {"behaviors": 4}}, 0).key
    maac = {"algorithms": [MAAC]}
    assert Cell("run", maac, 0).key != Cell("run", {**maac, MAAC: {"actor_lr": 0.1}}, 0).key


def test_welch_verdicts():
    assert welch([1, 1.1, 0.9], [0, 0.1, -0.1], "a>b")["verdict"] == "reproduced"
    assert welch([0, 0.1, -0.1], [1, 1.1, 0.9], "a>b")["verdict"] == "not reproduced"
    assert welch([0, 1, 2], [0.5, 1.5, 0.2], "a>b")["verdict"] == "inconclusive"
    assert welch([1], [0], "a>b")["verdict"] == "inconclusive"
    parts = [{"verdict": "reproduced"}, {"verdict": "inconclusive"}]
    assert combine(parts) == "inconclusive"
    assert combine([*parts, {"verdict": "not reproduced"}]) == "not reproduced"


def test_success_claims_are_ruled_greedy_and_with_epsilon():
    """C8 holds only when it holds under both evaluations of the protocol: here MBMARL wins
    greedy and loses with epsilon, so the claim is not reproduced."""

    def algo(greedy, eps):
        stat = lambda v: {"per_seed": v}  # noqa: E731
        return {"success_rate": stat(greedy), "agent_success_rate": stat(greedy),
                "explore": {"success_rate": stat(eps), "agent_success_rate": stat(eps)}}

    s = {"table_ga": {"n=4": {"algorithms": {
        MBMARL: algo([0.9, 0.95, 0.92], [0.1, 0.12, 0.11]),
        GRADIENT: algo([0.2, 0.25, 0.22], [0.5, 0.55, 0.52]),
    }}}}
    (c8,) = claims(s)
    verdicts = {p["comparison"]: p["verdict"] for p in c8["comparisons"]}
    assert verdicts["success_rate: MBMARL vs gradient"] == "reproduced"
    assert verdicts["success_rate (eps): MBMARL vs gradient"] == "not reproduced"
    assert c8["verdict"] == "not reproduced"


@pytest.mark.parametrize("args, needle", [
    (["--scale", "huge"], "unknown scale"),
    (["--only", "fig5,fig99"], "unknown experiment"),
    (["--seeds", "0"], "--seeds"),
])
def test_bad_requests_are_one_line_and_write_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "x"
    assert cli.main(["reproduce", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_out_made_under_another_scale_is_refused(uninterrupted, capsys):
    assert cli.main(["reproduce", "--scale", "quick", "--only", "fig10", "--out",
                     str(uninterrupted)]) == 2
    assert "at scale 'smoke'" in capsys.readouterr().err
