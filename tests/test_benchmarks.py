"""benchmarks/gpu.sh in tiny mode on the CPU: one compact JSON line per benchmark and setting,
each with its keys (the GPU run prints the same lines at full size)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu.sh"


@pytest.fixture(scope="module")
def tiny_run():
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MBMARL_BENCH_")}
    env.update(
        PYTHON=sys.executable,
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}",
        JAX_PLATFORMS="cpu",
        MBMARL_BENCH_TINY="1",
    )
    proc = subprocess.run(
        ["bash", str(SCRIPT)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    return proc


def _lines(proc):
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    rows = [json.loads(ln) for ln in lines]
    for ln, row in zip(lines, rows, strict=True):
        assert ln == json.dumps(row, separators=(",", ":")), "not compact JSON"
        assert isinstance(row, dict)
    return rows


@pytest.mark.slow  # all three benchmarks in subprocesses: about a minute and a half
def test_gpu_sh_tiny_prints_one_json_line_each(tiny_run):
    proc = tiny_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = _lines(proc)
    names = [r["benchmark"] for r in rows]
    assert names == ["devices", "env", "online", "online", "bcq"], names
    for r in rows:
        assert "error" not in r, r
        assert r["tiny"] is True
        assert r["jax_devices"] == ["cpu:0"]

    dev = rows[0]
    assert dev["backend"] == "cpu" and dev["device_kinds"] == ["cpu"] and dev["jax_version"]

    env = rows[1]
    for k in ("agent_steps_per_s", "agents", "steps", "seconds", "backend", "points"):
        assert k in env
    assert env["agent_steps_per_s"] > 0 and env["agents"] == 64

    online = rows[2:4]
    assert [r["seeds"] for r in online] == [1, 2]
    for r in online:
        assert r["matmul_gflops"] > 0 and r["small_matmul_gflops"] > 0
        assert r["backend"] == "cpu"
        assert r["results"], r
        for res in r["results"]:
            assert {"algorithm", "seeds", "agent_steps_per_s", "seconds"} <= set(res)
            assert res["seeds"] == r["seeds"] and res["agent_steps_per_s"] > 0

    bcq = rows[4]
    assert bcq["batch_size"] == 32
    assert bcq["d3rlpy_installed"] is (bcq["mode"] == "compared")
    for k in (
        "update_ratio",
        "end_to_end_ratio",
        "ours_updates_per_s",
        "ours_update_seconds",
        "d3rlpy_updates_per_s",
        "ours_end_to_end_seconds",
        "ours_end_to_end_updates_per_s",
        "d3rlpy_end_to_end_seconds",
        "d3rlpy_end_to_end_updates_per_s",
        "ours_return",
        "d3rlpy_return",
        "ours_end_to_end_return",
        "d3rlpy_end_to_end_return",
        "end_to_end_updates",
    ):
        assert k in bcq, k
    assert bcq["ours_updates_per_s"] > 0 and bcq["ours_end_to_end_updates_per_s"] > 0
    per_epoch = bcq["end_to_end_updates_per_epoch"]
    assert bcq["end_to_end_updates"] == bcq["end_to_end_epochs"] * per_epoch
    assert bcq["ours_end_to_end_repeat_identical"] is True
    if bcq["mode"] == "ours_only":  # the project's venv has no d3rlpy: our side only
        assert bcq["update_ratio"] is None and bcq["end_to_end_ratio"] is None
        assert bcq["d3rlpy_return"] is None and bcq["d3rlpy_end_to_end_seconds"] is None
    else:
        assert bcq["update_ratio"] > 0 and bcq["end_to_end_ratio"] > 0


def test_gpu_sh_rejects_unknown_arguments():
    proc = subprocess.run(
        ["bash", str(SCRIPT), "--bogus"], cwd=ROOT, capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2
    assert proc.stdout == "" and "unknown argument --bogus" in proc.stderr


def test_bench_online_set_overrides_a_learner_and_rejects_others():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from bench_online import learner_configs
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    from mbmarl.support.errors import InputError

    cfgs = learner_configs(["mbmarl", "maac"], ["mbmarl.batch_size=1", "mbmarl.hidden=[8]"])
    assert cfgs["mbmarl"].batch_size == 1 and tuple(cfgs["mbmarl"].hidden) == (8,)
    assert cfgs["maac"] == type(cfgs["maac"])()  # untouched
    for bad in ("reinforce.lr=1", "mbmarl", "mbmarl.no_such_field=1"):
        with pytest.raises(InputError):
            learner_configs(["mbmarl", "maac"], [bad])
