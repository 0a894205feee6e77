"""``mbmarl export onnx RUN --algorithm maac|reinforce|bcq``: one seed's networks as a policy
bundle with no model (numpy only): ``weights.npz`` holds ``actor/scale [n, D]`` and
``actor/layers/k/{w, b}`` stacked over agents, ``bundle.json``'s ``actor_out`` says whether the
output is squashed (MAAC: tanh) before the greedy argmax (:mod:`mbmarl.deploy.actor_runtime`);
plain BCQ (``actor_out: bcq``) holds its one Q network and generative network for every agent
(``actor/q``, ``actor/g``) and its ``tau``."""

from __future__ import annotations

import jax
import numpy as np

from mbmarl.support.errors import InputError
from mbmarl.support.names import BCQ, MAAC, REINFORCE

OUT = {MAAC: "tanh", REINFORCE: "none", BCQ: BCQ}  # BCQ: its rule, Eq. 1


def actor_layers(algorithm: str, params) -> dict:
    """The agents' networks in the library's MLP layout (scale, then ReLU layers)."""
    p = jax.tree_util.tree_map(np.asarray, params)
    if algorithm == REINFORCE:  # a shared layer and its policy head (the value head unused)
        return {"scale": p["scale"], "layers": [p["shared"], p["policy"]]}
    return {"scale": p["scale"], "layers": list(p["layers"])}


def export_run_actor(run, out, algorithm: str, seed: int | None = None,
                     overwrite: bool = False) -> dict:
    from mbmarl.artifacts.folders import atomic_folder, check_folder_out
    from mbmarl.artifacts.treeio import flatten
    from mbmarl.deploy.bundle import policy_head, provenance, seal, trained_seed
    from mbmarl.deploy.policy_bundle import FORMAT
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline.folder import RunFolder

    if algorithm not in OUT:
        raise InputError(f"{algorithm} has no actor bundle (those: {', '.join(OUT)})")
    check_folder_out(out, overwrite, kind=FORMAT)  # before any work
    folder = RunFolder(run)
    cfg, spec = folder.read_config()
    more = {}
    if algorithm == BCQ:  # the behavior set's plain BCQ: one policy for every agent
        from mbmarl.pipeline.behaviors import load_behaviors

        seed = cfg.seed_list[0] if seed is None else int(seed)
        if seed not in cfg.seed_list:
            raise InputError(f"{run}: no seed {seed} (seeds {cfg.seed_list})")
        bs = load_behaviors(folder.behaviors(seed))
        tree = jax.tree_util.tree_map(np.asarray, {"q": bs.bcq, "g": bs.g})
        more["tau"] = float(bs.info["tau"])
    else:
        seed = trained_seed(run, folder, cfg, seed)
        params = folder.load_params(seed, [algorithm]).get(algorithm)
        if not params:
            raise InputError(f"{run}: seed_{seed}/params.npz holds no '{algorithm}' parameters")
        tree = actor_layers(algorithm, params)
    env = make_env(spec)
    arrays = flatten("actor", tree, {})
    with atomic_folder(out, overwrite=overwrite, kind=FORMAT) as tmp:
        np.savez(tmp / "weights.npz", **{k: np.asarray(v, np.float32) for k, v in arrays.items()})
        meta = {
            **policy_head(algorithm, env, cfg.comm.loss, provenance(run, seed, spec)),
            "state": "each agent's own observation (position in the box's frame, reading)",
            "actor_out": OUT[algorithm],
            **more,
        }
        return seal(tmp, meta)
