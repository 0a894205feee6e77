"""``mbmarl export onnx RUN --out BUNDLE``: one seed of a trained run as a deployable bundle.

BUNDLE/bundle.json            what the runtime needs to know (see :func:`export_bundle`), the
                              sha256 of every file, and one hash over all of it
BUNDLE/weights.npz            the same networks as plain arrays (:mod:`.runtime` reads it)
BUNDLE/behavior_<k>.onnx      behavior k with BCQ's admission filter inside: obs -> action
BUNDLE/selector_agent_<i>.onnx  agent i's behavior selector: inputs -> behavior id
BUNDLE/bcq.onnx               the plain BCQ policy (single-behavior baseline)
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from mbmarl import __version__
from mbmarl.algos.registry import BCQ, MBMARL
from mbmarl.artifacts.folders import atomic_folder, check_folder_out, write_json
from mbmarl.artifacts.treeio import flatten
from mbmarl.deploy.bundle_files import bundle_hash, sha256_file
from mbmarl.deploy.runtime import FORMAT, VERSION
from mbmarl.support.errors import InputError

LEARNER = MBMARL


def _take(tree, i: int):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


def trained_seed(run, folder, cfg, seed: int | None) -> int:
    """The seed to export (the run's first by default), one the run has parameters of."""
    seed = cfg.seed_list[0] if seed is None else int(seed)
    if seed not in cfg.seed_list:
        raise InputError(f"{run}: no seed {seed} (seeds {cfg.seed_list})")
    if not folder.params(seed).is_file():
        raise InputError(f"{run}: seed_{seed}/params.npz is missing (no trained parameters)")
    return seed


def load_trained(run, seed: int | None = None):
    """``(cfg, spec, env, seed, behavior_set, selector params stacked over agents)`` of a run
    folder; a one-line error when it has no trained selectors."""
    from mbmarl.algos import candidates
    from mbmarl.algos.registry import get
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline.behaviors import check_fits, load_behaviors
    from mbmarl.pipeline.folder import RunFolder

    folder = RunFolder(run)
    cfg, spec = folder.read_config()
    if LEARNER not in [a.name for a in cfg.chosen()]:
        raise InputError(f"{run}: the run did not train MBMARL selectors (algorithms "
                          f"{[a.name for a in cfg.chosen()]}); nothing to export")
    picks = tuple(cfg.section(get(LEARNER)).behaviors)
    if picks != candidates.DEFAULT:  # the bundle holds the BCQ behaviors and nothing else
        raise InputError(f"{run}: its selectors pick among {', '.join(picks)}; a bundle holds "
                          f"the BCQ behaviors only ({candidates.KEY} = {list(candidates.DEFAULT)})")
    seed = trained_seed(run, folder, cfg, seed)
    env = make_env(spec)
    bs = load_behaviors(folder.behaviors(seed))
    check_fits(bs, env, folder.behaviors(seed))
    sel = folder.load_params(seed, [LEARNER])[LEARNER]
    if not sel:
        raise InputError(f"{run}: seed_{seed}/params.npz holds no '{LEARNER}' parameters")
    return cfg, spec, env, seed, bs, sel, cfg.section(get(LEARNER))


def export_bundle(run, out, seed: int | None = None, overwrite: bool = False) -> dict:
    """Write the bundle; returns its ``bundle.json`` content. ``overwrite`` replaces only a
    bundle, never the run it reads from nor a folder that is not ours."""
    check_folder_out(out, overwrite, kind=FORMAT)  # before any work
    # here, not at the top: the bundles without a graph (planners, actors) share this module
    # and must export on an install without the onnx extra
    import onnx

    from mbmarl.deploy.onnx_graphs import OPSET, bcq_model, selector_model

    cfg, spec, env, seed, bs, sel, sel_cfg = load_trained(run, seed)
    n, nb = env.num_agents, bs.n
    models = {f"behavior_{k}.onnx": bcq_model(bs.behavior(k), bs.g, bs.tau, f"behavior_{k}")
              for k in range(nb)}
    models |= {f"selector_agent_{i}.onnx": selector_model(
        _take(sel, i), f"selector_agent_{i}", i, int(sel_cfg.switch_interval)) for i in range(n)}
    models[f"{BCQ}.onnx"] = bcq_model(bs.bcq, bs.g, bs.tau, BCQ)
    with atomic_folder(out, overwrite=overwrite, kind=FORMAT) as tmp:
        for name, model in models.items():
            onnx.save(model, tmp / name)
        arrays = {}
        for name, tree in (("behaviors", bs.q), ("g", bs.g), (BCQ, bs.bcq), ("selectors", sel)):
            flatten(name, jax.device_get(tree), arrays)
        np.savez(tmp / "weights.npz", **{k: v.astype(np.float32) for k, v in arrays.items()})
        meta = {
            "format": FORMAT,
            "version": VERSION,
            **provenance(run, seed, spec),
            "num_agents": n,
            "agent_order": [f"agent_{i}" for i in range(n)],
            "selector_input": "own state first, then agents i+1, i+2, ... (mod n) as last "
                              "received; each state is the observation below",
            "obs_dim": int(env.obs_dim),
            "num_actions": int(env.num_actions),
            "obs_scale": [float(v) for v in np.asarray(env.obs_scale())],
            "tau": float(bs.tau),
            "num_behaviors": nb,
            "switch_interval": int(sel_cfg.switch_interval),
            "trained_comm_loss": float(cfg.comm.loss),
            "onnx_opset": OPSET,
            "models": {
                "behaviors": [f"behavior_{k}.onnx" for k in range(nb)],
                "selectors": [f"selector_agent_{i}.onnx" for i in range(n)],
                BCQ: f"{BCQ}.onnx",
            },
        }
        return seal(tmp, meta)


def provenance(run, seed: int, spec) -> dict:
    """What a bundle records of where it came from: the package, the run, its seed and config,
    the environment."""
    return {"mbmarl_version": __version__, "source_run": str(Path(run).resolve()),
            "source_seed": seed, "source_config_sha256": sha256_file(Path(run) / "config.json"),
            "env_spec": spec.to_dict()}


def policy_head(algorithm: str, env, comm_loss: float, source: dict) -> dict:
    """What every policy bundle's bundle.json begins with: its format, the algorithm, where it
    came from (``source``), the sizes and the link's loss it was made for."""
    from mbmarl.deploy.policy_bundle import FORMAT, VERSION

    return {"format": FORMAT, "version": VERSION, "algorithm": algorithm, **source,
            "num_agents": int(env.num_agents), "obs_dim": int(env.obs_dim),
            "num_actions": int(env.num_actions), "trained_comm_loss": float(comm_loss)}


def seal(folder: Path, meta: dict) -> dict:
    """``meta`` with the sha256 of every model and weights file in ``folder`` and one hash
    over all of it, written as the folder's bundle.json."""
    meta = {**meta, "files": {p.name: sha256_file(p) for p in sorted(folder.iterdir())
                              if p.suffix in (".onnx", ".npz")}}
    meta["hash"] = bundle_hash(meta)
    write_json(folder / "bundle.json", meta)
    return meta
