"""The small MLPs, as plain pytrees: ``{"scale": [in], "layers": [{"w", "b"}, ...]}``.

Plain arrays (no framework state) so R&ESN can perturb a layer directly and a robot can run a
policy with numpy alone. "Two-layer fully connected, hidden size 256" (the paper, for DQN, BCQ
and the selectors) is read as two linear layers: input -> 256 -> ReLU -> output, consistent with
its MAAC actor ("two layers ... the first followed by a ReLU, the second by a Tanh").
Inputs are divided by ``scale`` (e.g. the field's extent and maximum concentration).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp


def init_mlp(key, sizes: Sequence[int], scale=None) -> dict:
    """He-uniform weights (PyTorch's default bounds), zero biases."""
    layers = []
    for k, (fan_in, fan_out) in zip(
        jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:], strict=True), strict=True
    ):
        bound = 1.0 / jnp.sqrt(fan_in)
        kw, kb = jax.random.split(k)
        layers.append(
            {
                "w": jax.random.uniform(kw, (fan_in, fan_out), jnp.float32, -bound, bound),
                "b": jax.random.uniform(kb, (fan_out,), jnp.float32, -bound, bound),
            }
        )
    scale = jnp.ones(sizes[0], jnp.float32) if scale is None else jnp.asarray(scale, jnp.float32)
    return {"scale": scale, "layers": layers}


def apply_mlp(params: dict, x, hidden=jax.nn.relu, out=None):
    h = x / jax.lax.stop_gradient(params["scale"])  # a fixed input scale, never trained
    layers = params["layers"]
    for layer in layers[:-1]:
        h = hidden(h @ layer["w"] + layer["b"])
    h = h @ layers[-1]["w"] + layers[-1]["b"]
    return out(h) if out is not None else h


def mlp_sizes(in_dim: int, hidden: Sequence[int], out_dim: int) -> list[int]:
    return [int(in_dim), *(int(h) for h in hidden), int(out_dim)]
