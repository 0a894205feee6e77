"""R&ESN: replicate a Q-network and embed structured noise (Sect. II-B).

Each replica gets, for every layer, noise drawn from U(-m, m) added to that layer's weight
matrix, where m is the mean absolute weight of that layer. The paper's text says "based on the
average of the absolute weight values in each layer"; its formula writes a sum, which for a
256-wide layer would be hundreds of times every weight and destroy the policy, so we follow the
text. Biases are left as they are (the text speaks of weights). ``noise_scale`` multiplies m
(1 = the paper).
"""

from __future__ import annotations

from functools import partial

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


def action_agreement(q_stack, q_ref, g_params, states, tau):
    """Mean fraction of ``states`` on which each stacked copy's eq.-1 action equals
    ``q_ref``'s (1: the copies act exactly like the original)."""
    from mbmarl.algos.bcq import bcq_act

    ref = bcq_act(q_ref, g_params, states, tau)
    acts = jax.vmap(lambda q: bcq_act(q, g_params, states, tau))(q_stack)
    return (acts == ref[None]).mean()


@partial(jax.jit, static_argnums=2)
def _agreement_at(key, q_params, k, g_params, states, tau, scale):
    copies = replicate_with_noise(key, q_params, k, 1.0)
    # the same draw at every scale: the noise is scale x (copy - original), so the agreement
    # falls (nearly) monotonically with the scale and bisection finds it
    noisy = jax.tree_util.tree_map(lambda c, o: o + scale * (c - o), copies, q_params)
    return action_agreement(noisy, q_params, g_params, states, tau)


def calibrated_scale(key, q_params, k: int, g_params, states, tau, target: float,
                     iters: int = 14, lo: float = 1e-3, hi: float = 10.0) -> float:
    """The noise scale (ours, not the paper's) at which the ``k`` R&ESN copies that
    :func:`replicate_with_noise` draws from ``key`` agree with the original on ``target`` of
    the test states, on average: bisection on a log scale between ``lo`` and ``hi``."""
    lo_l, hi_l = jnp.log(lo), jnp.log(hi)
    for _ in range(iters):
        mid = 0.5 * (lo_l + hi_l)
        if float(_agreement_at(key, q_params, k, g_params, states, tau, jnp.exp(mid))) > target:
            lo_l = mid
        else:
            hi_l = mid
    return float(jnp.exp(0.5 * (lo_l + hi_l)))
