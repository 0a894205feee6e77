"""The core install is what the main job needs; the extras bring the rest, and a command that
needs a missing extra says which in one line (exit 2), before it writes anything."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

from mbmarl.support.optional import EXTRA_OF, EXTRAS, missing

ROOT = Path(__file__).resolve().parents[1]
# every optional package made unfindable, as in an install without the extras
BLOCK = f"""import sys
class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {sorted(EXTRA_OF)!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, _Absent())
"""


def _names(reqs) -> set[str]:
    return {re.split(r"[\[=<>!~ ]", r, maxsplit=1)[0] for r in reqs}


def test_the_extras_table_is_pyprojects():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    for extra, modules in EXTRAS.items():
        assert _names(extras[extra]) == set(modules), extra
    assert not _names(project["dependencies"]) & set(EXTRA_OF)  # none of them in the core
    assert extras["all"] == [f"mbmarl[{','.join(EXTRAS)}]"]


def test_the_main_job_imports_without_any_extra():
    code = BLOCK + (
        "import mbmarl\n"
        "from mbmarl.cli import build_parser\n"
        "build_parser()\n"
        "from mbmarl.algos import registry\n"
        "registry.algorithms()\n"
        "import mbmarl.pipeline.job, mbmarl.pipeline.phases, mbmarl.pipeline.run_report\n"
        "import mbmarl.reporting.plots, mbmarl.envs.registry, mbmarl.reproduce.runner\n"
        # bundles without a graph export on the core alone
        "import mbmarl.deploy.planner_export, mbmarl.deploy.actor_export, mbmarl.deploy.bundle\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_command_that_needs_a_missing_extra_says_which(tmp_path):
    field = tmp_path / "plume.nc"
    field.write_bytes(b"\x89HDF\r\n\x1a\n")  # read as netCDF: needs the netcdf extra
    code = BLOCK + ("from mbmarl.cli import entry\n"
                    f"sys.argv = ['mbmarl', 'field', 'stats', '--field', {str(field)!r}]\n"
                    "entry()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "xarray" in lines[0] and "mbmarl[netcdf]" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plume.nc"]


def test_missing_names_only_optional_packages():
    assert "mbmarl[onnx]" in missing(ModuleNotFoundError("no onnx", name="onnx.helper"))
    assert missing(ModuleNotFoundError("no jax", name="jax")) is None
    assert missing(ValueError("onnx")) is None
