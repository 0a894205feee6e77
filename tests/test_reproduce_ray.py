"""``mbmarl reproduce --backend ray`` against the local backend (its own file, so the test
runner can run it beside the other reproduction tests)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from mbmarl import cli

# starting Ray and its workers, each compiling the study afresh: about two and a half minutes
pytestmark = pytest.mark.slow

ONLY = ["--scale", "smoke", "--only", "fig10"]  # as the smoke_fig10 fixture ran it


def test_ray_backend_gives_the_local_results(smoke_fig10, tmp_path):
    """On a local Ray instance (started by the command; a fresh process, as a user runs it)."""
    pytest.importorskip("ray")
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "mbmarl.cli", "reproduce", *ONLY, "--out", str(out),
           "--backend", "ray"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600,
                   env={**os.environ, "JAX_PLATFORMS": "cpu"})
    a = json.loads((smoke_fig10 / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert a == b


# here, not with the other bad requests: "auto" would find a Ray that another test started
@pytest.mark.parametrize("address", ["127.0.0.1:1", "auto"])
def test_unreachable_address_is_one_line_and_writes_nothing(tmp_path, capsys, address):
    pytest.importorskip("ray")
    out = tmp_path / "x"
    assert cli.main(["reproduce", "--out", str(out), "--backend", "ray", "--address",
                     address]) == 2
    err = capsys.readouterr().err.strip()
    assert "Ray" in err and len(err.splitlines()) == 1
    assert not out.exists()
