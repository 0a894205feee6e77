"""Does capping XLA's instruction set change what this CPU computes? 300 Adam steps of a
4-256-256-6 network on fixed data, the parameters' hash and the time, under one cap:

    for isa in default AVX512 AVX2 AVX SSE4_2; do
      XLA_FLAGS=$([ $isa = default ] || echo --xla_cpu_max_isa=$isa) \\
        .venv/bin/python benchmarks/probe_isa.py $isa
    done

Two CPUs that print the same hash under the same cap compute these sums alike.
"""

from __future__ import annotations

import hashlib
import sys
import time

import jax
import numpy as np
import optax

from mbmarl.core.nets import apply_mlp, init_mlp


def main(label: str) -> str:
    p = init_mlp(jax.random.PRNGKey(0), [4, 256, 256, 6])
    x = jax.random.normal(jax.random.PRNGKey(1), (512, 4)) * 30
    y = jax.random.normal(jax.random.PRNGKey(2), (512, 6))
    opt = optax.adam(1e-3)

    def loss(q):
        return ((apply_mlp(q, x) - y) ** 2).mean()

    @jax.jit
    def train(q):
        def step(c, _):
            q, s = c
            u, s = opt.update(jax.grad(loss)(q), s, q)
            return (optax.apply_updates(q, u), s), None
        return jax.lax.scan(step, (q, opt.init(q)), None, length=300)[0][0]

    t = time.perf_counter()
    out = jax.block_until_ready(train(p))
    t = time.perf_counter() - t
    leaves = jax.tree_util.tree_leaves(out)
    h = hashlib.sha256(b"".join(np.asarray(v).tobytes() for v in leaves)).hexdigest()[:16]
    print(f"{label}: parameters {h}, {t:.2f} s (compile included), loss {float(loss(out)):.6f}")
    return h


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "default")
