"""Hostile deploy bundles: a bundle is closed (it reads only the plain files inside its folder
that its verified ``files`` list names), and ``deploy simulate`` refuses sizes it cannot hold.

Every case, through ``mbmarl.cli.main``: exit 2, one ``mbmarl: error:`` line, no traceback,
nothing written or deleted. The bundle here is tiny (grid env, hidden 8, untrained): every
case is refused before any mission is flown, so nothing compiles."""

from __future__ import annotations

import hashlib
import json
import shutil
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import pytest
from hostile import refused

from mbmarl import cli
from mbmarl.algos.registry import MBMARL
from mbmarl.core.nets import init_mlp
from mbmarl.deploy.bundle import export_bundle
from mbmarl.deploy.bundle_files import bundle_hash
from mbmarl.envs.registry import make_env
from mbmarl.pipeline.behaviors import BehaviorSet, save_behaviors
from mbmarl.pipeline.folder import RunFolder
from mbmarl.pipeline.run_config import RunConfig

AGENTS, BEHAVIORS = 2, 2



@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """A valid bundle of a hand-made run (no training)."""
    root = tmp_path_factory.mktemp("hostile_bundle")
    cfg = RunConfig.from_dict({"env": "grid", "agents": AGENTS, "max_steps": 10, "seeds": 1,
                               "algorithms": [MBMARL]})
    env = make_env(cfg.env_spec())
    folder = RunFolder(root / "run")
    folder.write_config(cfg, env.spec)
    d, a, scale = env.obs_dim, env.num_actions, env.obs_scale()
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    stack = lambda trees: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)
    net = lambda k, sizes, s: init_mlp(k, sizes, s)
    bs = BehaviorSet(
        q=stack([net(keys[k], [d, 8, a], scale) for k in range(BEHAVIORS)]),
        g=net(keys[4], [d, 8, a], scale),
        bcq=net(keys[5], [d, 8, a], scale),
        info={"tau": 0.3, "behaviors": BEHAVIORS},
    )
    save_behaviors(bs, folder.behaviors(0))
    sel = stack([net(k, [AGENTS * d, 8, BEHAVIORS], np.tile(scale, AGENTS))
                 for k in jax.random.split(keys[6], AGENTS)])
    folder.save_params(0, {MBMARL: sel})
    export_bundle(root / "run", root / "bundle")
    return root / "bundle"


@pytest.fixture
def work(made, tmp_path, monkeypatch) -> Path:
    """A copy of the bundle at ``tmp_path/b``; the working folder is ``tmp_path``."""
    monkeypatch.chdir(tmp_path)
    shutil.copytree(made, tmp_path / "b")
    return tmp_path


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _edit(bundle: Path, edit) -> None:
    """Edit bundle.json and recompute its hash, as an attacker would."""
    meta = json.loads((bundle / "bundle.json").read_text())
    edit(meta)
    meta["hash"] = bundle_hash(meta)
    (bundle / "bundle.json").write_text(json.dumps(meta))



SIM_ORT = ["deploy", "simulate", "b", "--missions", "2", "--backend", "onnxruntime"]


def test_a_valid_bundle_still_flies(work, capsys):
    assert cli.main([*SIM_ORT, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trials"] == 2


def test_model_at_an_absolute_path_isrefused(work, capsys):
    evil = work / "evil.onnx"
    shutil.copy(work / "b" / "behavior_0.onnx", evil)  # a working model: the old bug ran it
    _edit(work / "b", lambda m: m["models"].update(behaviors=[str(evil), "behavior_1.onnx"]))
    refused(SIM_ORT, work, capsys, "not in the bundle's verified file list", "bundle.json")


def test_model_outside_by_dotdot_isrefused(work, capsys):
    shutil.copy(work / "b" / "behavior_0.onnx", work / "x.onnx")
    _edit(work / "b", lambda m: m["models"].update(behaviors=["../x.onnx", "behavior_1.onnx"]))
    refused(SIM_ORT, work, capsys, "not in the bundle's verified file list")


def test_model_inside_but_not_listed_isrefused(work, capsys):
    shutil.copy(work / "b" / "behavior_0.onnx", work / "b" / "extra.onnx")
    _edit(work / "b", lambda m: m["models"].update(behaviors=["extra.onnx", "behavior_1.onnx"]))
    refused(SIM_ORT, work, capsys, "extra.onnx", "not in the bundle's verified file list")


@pytest.mark.parametrize("name", ["../outside.onnx", "/ABS/outside.onnx", "sub/../../outside.onnx"])
def test_files_entry_outside_the_bundle_is_refused_alike(work, capsys, name):
    """Listed (with its true hash) or not there at all, or there with another hash: the same
    line, which does not tell whether anything lies outside."""
    outside = work / "outside.onnx"
    shutil.copy(work / "b" / "behavior_0.onnx", outside)
    name = name.replace("/ABS", str(work))

    def point_at(digest):
        def edit(m):
            m["files"][name] = digest
            m["models"]["behaviors"][0] = name
        return edit

    pristine = work / "pristine"
    shutil.copytree(work / "b", pristine)
    lines = []
    for state in ("exists", "mismatch", "missing"):
        shutil.rmtree(work / "b")
        shutil.copytree(pristine, work / "b")
        digest = _sha(outside) if state != "mismatch" else "0" * 64
        _edit(work / "b", point_at(digest))
        if state == "missing":
            outside.unlink()
        line = refused(SIM_ORT, work, capsys, "is not a file of this bundle")
        lines.append(line)
        if state == "missing":
            shutil.copy(work / "b" / "behavior_0.onnx", outside)
    assert lines[0] == lines[1] == lines[2]
    assert "missing" not in lines[0] and "does not match" not in lines[0]


def test_member_that_links_out_of_the_bundle_is_refused_alike(work, capsys):
    outside = work / "target.onnx"
    shutil.copy(work / "b" / "behavior_0.onnx", outside)
    (work / "b" / "link.onnx").symlink_to(outside)
    _edit(work / "b", lambda m: (m["files"].update({"link.onnx": _sha(outside)}),
                                 m["models"]["behaviors"].__setitem__(0, "link.onnx")))
    there = refused(SIM_ORT, work, capsys, "'link.onnx' is not a file of this bundle")
    outside.unlink()  # a dangling link: the same line
    assert refused(SIM_ORT, work, capsys) == there


def test_bundle_json_that_links_out_isrefused(work, capsys):
    real = work / "elsewhere.json"
    shutil.move(work / "b" / "bundle.json", real)
    (work / "b" / "bundle.json").symlink_to(real)
    refused(SIM_ORT, work, capsys, "is not a file of this bundle")


def test_legal_missing_member_still_says_missing(work, capsys):
    (work / "b" / "behavior_1.onnx").unlink()
    refused(SIM_ORT, work, capsys, "behavior_1.onnx is missing")


def test_model_with_external_data_isrefused(work, capsys):
    """A listed model whose weights live in an external file would make onnxruntime read a
    path the bundle does not verify."""
    path = work / "b" / "behavior_0.onnx"
    model = onnx.load(path)
    tensor = model.graph.initializer[0]
    tensor.ClearField("raw_data")
    del tensor.float_data[:]
    tensor.data_location = onnx.TensorProto.EXTERNAL
    entry = tensor.external_data.add()
    entry.key, entry.value = "location", "../secret.bin"
    (work / "secret.bin").write_bytes(b"\0" * 4096)
    path.write_bytes(model.SerializeToString())
    _edit(work / "b", lambda m: m["files"].update({"behavior_0.onnx": _sha(path)}))
    refused(SIM_ORT, work, capsys, "behavior_0.onnx", "external data")


def test_weights_that_declare_a_huge_array_arerefused(work, capsys):
    """weights.npz whose npy header declares 40 GB in a few bytes (hash recomputed)."""
    path = work / "b" / "weights.npz"
    with zipfile.ZipFile(path, "a") as zf, zf.open("padding.npy", "w") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": "<f4", "fortran_order": False, "shape": (10**10,)})
        fh.write(b"\0" * 64)
    _edit(work / "b", lambda m: m["files"].update({"weights.npz": _sha(path)}))
    refused(["deploy", "simulate", "b", "--missions", "2"], work, capsys,
             "weights.npz", "uncompressed")


def test_weights_of_the_wrong_shape_arerefused(work, capsys):
    """A consistent, hashed bundle whose selector does not take n x obs_dim inputs."""
    path = work / "b" / "weights.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["selectors/layers/0/w"] = arrays["selectors/layers/0/w"][:, :-1]
    arrays["selectors/scale"] = arrays["selectors/scale"][:, :-1]
    np.savez(path, **arrays)
    _edit(work / "b", lambda m: m["files"].update({"weights.npz": _sha(path)}))
    refused(["deploy", "simulate", "b", "--missions", "2"], work, capsys, "selector 0")


@pytest.mark.parametrize("argv", [
    ["deploy", "simulate", "b", "--missions", "1000000000"],
    ["deploy", "simulate", "b", "--missions", "1000000000", "--backend", "onnxruntime"],
    ["bench", "deploy", "b", "--missions", "1000000000"],
], ids=["simulate", "simulate-onnxruntime", "bench"])
def test_huge_missions_refused_by_the_memory_estimate(work, capsys, monkeypatch, argv):
    import mbmarl.deploy.bench as bench
    import mbmarl.deploy.simulate as simulate

    def no_work(*args, **kw):
        raise AssertionError("missions flown before the size was checked")

    monkeypatch.setattr(simulate, "fly", no_work)
    monkeypatch.setattr(simulate, "bundle_env", no_work)
    monkeypatch.setattr(bench, "bench_deploy", no_work)
    refused(argv, work, capsys, "1,000,000,000 missions", "GiB of memory", "limit")


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m.update(num_agents=10**9), "num_agents"),
    (lambda m: m.update(tau="x"), "tau"),
    (lambda m: m.update(models={"behaviors": []}), "models"),
    (lambda m: m["files"].update({"weights.npz": "not a digest"}), "sha256"),
], ids=["agents", "tau", "models", "digest"])
def test_malformed_settings_are_one_line(work, capsys, edit, needle):
    _edit(work / "b", edit)
    refused(["deploy", "simulate", "b", "--missions", "2"], work, capsys, needle)
