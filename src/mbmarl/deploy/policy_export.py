"""``mbmarl export onnx RUN --algorithm recurrent|belief-input``: one seed's searcher with
memory as a policy bundle (:mod:`mbmarl.deploy.policy_bundle` describes the files)."""

from __future__ import annotations

import jax
import numpy as np
import onnx

from mbmarl.artifacts.folders import atomic_folder, check_folder_out
from mbmarl.artifacts.treeio import flatten
from mbmarl.deploy.bundle import policy_head, provenance, seal, trained_seed
from mbmarl.deploy.onnx_graphs import OPSET, recurrent_model
from mbmarl.deploy.policy_bundle import ALGORITHMS, FORMAT, MODEL
from mbmarl.support.errors import InputError


def memory_algorithms(cfg) -> list[str]:
    """The searchers with memory a run trained, in the registry's order."""
    return [a.name for a in cfg.chosen() if a.name in ALGORITHMS]


def export_policy_bundle(run, out, algorithm: str, seed: int | None = None,
                         overwrite: bool = False) -> dict:
    from mbmarl.algos.belief_input import belief_settings, encoder_constants, feature_dim
    from mbmarl.algos.registry import BELIEF_INPUT, get
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline.folder import RunFolder

    check_folder_out(out, overwrite, kind=FORMAT)  # before any work
    folder = RunFolder(run)
    cfg, spec = folder.read_config()
    if algorithm not in memory_algorithms(cfg):
        raise InputError(f"{run}: the run did not train {algorithm!r} (algorithms "
                          f"{[a.name for a in cfg.chosen()]})")
    seed = trained_seed(run, folder, cfg, seed)
    params = jax.device_get(folder.load_params(seed, [algorithm])[algorithm])
    if not params:
        raise InputError(f"{run}: seed_{seed}/params.npz holds no '{algorithm}' parameters")
    env = make_env(spec)
    features = int(np.shape(params["scale"])[0])
    arrays = flatten("policy", params, {})
    more = {}
    if algorithm == BELIEF_INPUT:
        section = cfg.section(get(algorithm))
        consts = encoder_constants(env, section)
        more["belief_config"] = belief_settings(section)  # to rebuild it for another box
        if feature_dim(consts) != features:
            raise InputError(f"{run}: the policy reads {features} features, its belief "
                              f"gives {feature_dim(consts)} (trained by another version?)")
        flatten("belief", consts, arrays)
    model = recurrent_model(params, algorithm.replace("-", "_"))
    with atomic_folder(out, overwrite=overwrite, kind=FORMAT) as tmp:
        onnx.save(model, tmp / MODEL)
        np.savez(tmp / "weights.npz", **{k: np.asarray(v, np.float32) for k, v in arrays.items()})
        meta = {
            **policy_head(algorithm, env, cfg.comm.loss, provenance(run, seed, spec)),
            "hidden": int(np.shape(params["gru"]["u"])[0]),
            "feature_dim": features,
            "state": "each agent's own observation (position in the box's frame, reading); "
                     "belief-input also fuses the states the others send",
            **more,
            "onnx_opset": OPSET,
            "model": MODEL,
        }
        return seal(tmp, meta)
