"""ONNX and numpy-runtime parity of an exported bundle against the JAX policies on 10,000
states: ``python results/deploy/parity.py RUN BUNDLE`` (prints JSON; seed 0 of RUN)."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import onnxruntime as ort

from mbmarl.algos.bcq import admitted
from mbmarl.core.nets import apply_mlp
from mbmarl.deploy.runtime import Bundle, NumpyModels
from mbmarl.pipeline.behaviors import load_behaviors

run, root = sys.argv[1], sys.argv[2]
b = Bundle.load(root)
bs = load_behaviors(f"{run}/seed_0/behaviors")
rng = np.random.default_rng(0)
obs = (rng.uniform(-0.1, 1.1, (10000, b.obs_dim)) * np.array(b.meta["obs_scale"]))
obs = obs.astype(np.float32)
out = {}
for k in range(b.meta["num_behaviors"]):
    sess = ort.InferenceSession(f"{root}/behavior_{k}.onnx")
    action, q, ok = sess.run(None, {"obs": obs})
    jok = np.asarray(admitted(bs.g, obs, bs.tau))
    jq = np.asarray(apply_mlp(bs.behavior(k), obs))
    ja = np.asarray(bs.act(k, jnp.asarray(obs)))
    diff = np.abs(q - jq)[jok]
    out[f"behavior_{k}"] = {
        "actions_equal": float((action == ja).mean()),
        "numpy_equal": float((NumpyModels(b).behavior(k, obs) == ja).mean()),
        "admitted_equal": float((ok == jok).mean()),
        "max_abs": float(diff.max()),
        "max_rel": float((diff / np.maximum(1, np.abs(jq)[jok])).max()),
        "q_range": [float(jq.min()), float(jq.max())],
    }
n = b.num_agents
inputs = np.concatenate([obs[np.random.default_rng(s).permutation(len(obs))] for s in range(n)], 1)
for i in range(n):
    v, c = ort.InferenceSession(f"{root}/selector_agent_{i}.onnx").run(None, {"inputs": inputs})
    jv = np.asarray(apply_mlp(jax.tree_util.tree_map(jnp.asarray, b.selectors[i]), inputs))
    out[f"selector_{i}"] = {
        "choice_equal": float((c == jv.argmax(-1)).mean()),
        "max_abs": float(np.abs(v - jv).max()),
        "max_value": float(np.abs(jv).max()),
    }
print(json.dumps(out, indent=1))
