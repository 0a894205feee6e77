"""R&ESN: replicate a Q-network and embed structured noise (Sect. II-B).

Each replica gets, for every layer, noise drawn from U(-m, m) added to that layer's weight
matrix, where m is the mean absolute weight of that layer. The paper's text says "based on the
average of the absolute weight values in each layer"; its formula writes a sum, which for a
256-wide layer would be hundreds of times every weight and destroy the policy, so we follow the
text. Biases are left as they are (the text speaks of weights). ``noise_scale`` multiplies m
(1 = the paper).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def replicate_with_noise(key, q_params: dict, k: int, noise_scale: float = 1.0) -> dict:
    """``k`` noisy copies of ``q_params``, stacked on a new leading axis."""

    def one(key):
        layers = []
        for lk, layer in zip(
            jax.random.split(key, len(q_params["layers"])), q_params["layers"], strict=True
        ):
            w = layer["w"]
            m = noise_scale * jnp.abs(w).mean()
            layers.append(
                {"w": w + jax.random.uniform(lk, w.shape, w.dtype, -m, m), "b": layer["b"]}
            )
        return {"scale": q_params["scale"], "layers": layers}

    return jax.vmap(one)(jax.random.split(key, k))
