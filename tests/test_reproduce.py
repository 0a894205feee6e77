"""mbmarl reproduce at smoke scale: report and claims, resume after kill -9 to the identical
results.json, Ray gives what local gives, bad requests are one line before any work.

The experiment used is fig10 (two cells, one agent: the cheapest to compile); every experiment's
cell plan is checked without running it."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from mbmarl import cli
from mbmarl.algos.candidates import BEHAVIORS
from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.experiments import EXPERIMENTS
from mbmarl.reproduce.paper_report import claims, combine, welch
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import plan

ONLY = ["--scale", "smoke", "--only", "fig10"]  # as the smoke_fig10 fixture ran it


@pytest.fixture(scope="module")
def uninterrupted(smoke_fig10):
    return smoke_fig10


def test_report_rules_on_the_claims_and_keeps_every_cell(uninterrupted):
    res = json.loads((uninterrupted / "results.json").read_text())
    assert set(res["experiments"]) == {"fig10"}
    assert set(res["experiments"]["fig10"]) == {"blue", "green"}
    algos = res["experiments"]["fig10"]["blue"]["algorithms"]
    assert set(algos) == {MBMARL, BCQ}
    assert algos[MBMARL]["success_rate"]["n"] == 1
    assert [c["id"] for c in res["claims"]] == ["C10"]
    assert res["claims"][0]["verdict"] == "inconclusive"  # one seed decides nothing
    assert len(list((uninterrupted / "cells").glob("*.json"))) == 2
    report = (uninterrupted / "report.md").read_text()
    assert "| C10 |" in report and "fig9" in report and "paired t-test" in report
    assert "Holm" in report


@pytest.mark.slow  # a study killed in a subprocess and resumed: half a minute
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


# ---- a damaged cell is rerun, not fatal (hostile input, issue 25) ----------------------------

DEEP = 100_000


def _json(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _no_result(d):
    d.pop("result")


def test_a_cell_without_result_is_rerun(smoke_fig10, tmp_path, capsys):
    out = tmp_path / "a"
    shutil.copytree(smoke_fig10, out, symlinks=True)
    cell, other = sorted((out / "cells").glob("*.json"))
    kept = other.stat().st_mtime_ns
    _json(cell, _no_result)
    capsys.readouterr()
    rc = cli.main(["reproduce", "--scale", "smoke", "--only", "fig10", "--out", str(out),
                   "--json"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "Traceback" not in err
    reruns = [line for line in err.splitlines() if "rerunning" in line]
    assert len(reruns) == 1 and cell.name in reruns[0], err
    assert "1 done, 1 to run" in err
    assert "result" in json.loads(cell.read_text())  # the cell is whole again
    assert other.stat().st_mtime_ns == kept  # the sound cell is not rerun
    a = json.loads((smoke_fig10 / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert a == b


def _wrong_types(d):
    d["result"]["algorithms"] = {MBMARL: {"curve": "up"}, BCQ: []}


def _other_cell(d):
    d["cell"]["seed"] = 7


DAMAGE = {  # what a killed disk, an editor or a stranger can leave (each: rerun, not fatal)
    "without result": lambda p: _json(p, _no_result),
    "truncated": lambda p: p.write_text(p.read_text()[: len(p.read_text()) // 2]),
    "not UTF-8": lambda p: p.write_bytes(b"\xff\xfe" + p.read_bytes()),
    "a list": lambda p: p.write_text("[]"),
    "wrong format": lambda p: _json(p, lambda d: d.update(format="other")),
    "wrong types": lambda p: _json(p, _wrong_types),
    "result of other algorithms": lambda p: _json(
        p, lambda d: d["result"]["algorithms"].pop(BCQ)),
    "another cell's": lambda p: _json(p, _other_cell),
    "curve of text": lambda p: _json(
        p, lambda d: d["result"]["algorithms"][BCQ].update(curve=["a"])),
    "100000 deep": lambda p: p.write_text("[" * DEEP + "]" * DEEP),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_cell_reads_as_missing(damage, smoke_fig10, tmp_path):
    """Every damage makes the cell's file read as not done (so it is rerun, as above; a
    report-only run says it is left out), with one log line naming the file; the sound file
    reads as done."""
    from mbmarl.reproduce.runner import finished_result
    from mbmarl.reproduce.scales import SCALES
    from mbmarl.reproduce.studies import plan

    (cells,) = plan(SCALES["smoke"], ["fig10"]).values()
    by_key = {c.key: c for cs in cells.values() for c in cs}
    path = tmp_path / "c.json"
    src = sorted((smoke_fig10 / "cells").glob("*.json"))[0]
    shutil.copy(src, path)
    cell = by_key[src.stem]
    logged = []
    assert finished_result(path, cell, logged.append) is not None and logged == []
    DAMAGE[damage](path)
    assert finished_result(path, cell, logged.append) is None
    assert len(logged) == 1 and str(path) in logged[0] and "rerunning" in logged[0], logged
    assert finished_result(path, cell, logged.append, report_only=True) is None
    assert "left out of the report" in logged[1] and "rerunning the" not in logged[1], logged


def test_c2_compares_both_sides_on_the_last_fifth_and_claims_share_one_holm_family():
    from mbmarl.reproduce.paper_report import _last

    assert _last([0.0] * 8 + [10.0, 10.0]) == 10.0  # the last 20 % of 10 episodes
    per = {"per_seed": [-1.0, -1.1, -0.9]}
    s = {"fig4b": {"n=4": {"algorithms": {MBMARL: {"final_avg_reward": per}},
                           "collection_avg_reward": {"per_seed": [-5.0, -5.2, -4.9]},
                           "collection_final_reward": {"per_seed": [0.5, 0.6, 0.4]}}},
         "fig4c": {f"behaviors={b}": {"algorithms": {MBMARL: {"final_avg_reward": {
             "per_seed": [b * 1.0, b * 2.0, b * 3.0]}}}} for b in (3, 4, 5, 6)}}
    c2, c3 = claims(s)
    (part,) = c2["comparisons"]
    assert part["b_mean"] == pytest.approx(0.5)  # the DQN's last fifth, not its whole mean
    assert part["test"] == "paired t" and c2["verdict"] == "not reproduced"
    (trend,) = c3["comparisons"]
    assert trend["slope"] == pytest.approx(2.0) and trend["test"].startswith("per-seed slope")
    from mbmarl.reporting.stats import holm

    assert [part["p_holm"], trend["p_holm"]] == pytest.approx(holm([part["p"], trend["p"]]))
    assert part["p_holm"] > part["p"]  # two claims: the correction bites


def test_reproduce_help_names_every_study(capsys):
    from mbmarl.reproduce.studies import STUDIES

    assert cli.main(["reproduce", "--help"]) == 0
    # argparse may wrap a line at a name's hyphen
    text = re.sub(r"-\s+", "-", " ".join(capsys.readouterr().out.split()))
    missing = [name for name in STUDIES if f"{name} (" not in text]
    assert not missing, missing


def test_a_cell_key_holds_the_sections_of_its_selectors_candidates():
    """A selector over infotaxis acts with [infotaxis]: changing it changes the cell; with the
    paper's candidates [infotaxis] is not the cell's (finished cells keep their keys)."""
    from mbmarl.algos.registry import GRADIENT, INFOTAXIS, MBMARL
    from mbmarl.reproduce.cells import Cell

    def key(behaviors, infotaxis):
        cfg = {"algorithms": [MBMARL], INFOTAXIS: infotaxis,
               "selector": {"behaviors": behaviors}}
        return Cell("run", cfg, 610).key

    strong = [GRADIENT, INFOTAXIS]
    assert key(strong, {"space_aware": True}) != key(strong, {"space_aware": False})
    assert key([BEHAVIORS], {"space_aware": True}) == key([BEHAVIORS], {"space_aware": False})
