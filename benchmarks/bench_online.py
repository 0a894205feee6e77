"""Online phase throughput: agent-steps per second of MBMARL selector training (phase 3).

Times one compiled chunk of ``--episodes`` full episodes of ``make_mbmarl``'s ``run_chunk`` (the
environment, the behaviors acting, the lossy communication and every agent's selector update
after every step), then the same episodes with the behaviors acting alone (no selectors, no
updates), so ``selector_training_share`` is the part of the time spent on the selectors. The
behaviors are R&ESN copies of an untrained BCQ network (throughput does not depend on training);
both loops are compiled before timing.

Run from a source checkout:

    python benchmarks/bench_online.py --json     # or: mbmarl bench online --json
    python benchmarks/bench_online.py --agents 8 --episodes 4

Prints one JSON object with ``--json`` (a table otherwise); errors are one line on stderr and
exit code 2.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp

from mbmarl.cli.common import ScriptParser, table
from mbmarl.errors import MbmarlError


def bench_online(agents: int = 4, episodes: int = 2, field=None, behaviors: int = 3) -> dict:
    """Selector training (MBMARL online) throughput with ``agents`` agents on one field
    (``None``: the built-in default field), against behavior inference alone."""
    from mbmarl.algos.bcq import BCQConfig, init_bcq
    from mbmarl.algos.resn import replicate_with_noise
    from mbmarl.algos.selector import SelectorConfig, behavior_actions, make_mbmarl
    from mbmarl.comm import CommConfig
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import resolve_field

    if agents < 1 or episodes < 1 or behaviors < 1:
        raise MbmarlError("--agents, --episodes and --behaviors must be >= 1")
    env = PlumeEnv(resolve_field(field), agents)
    params = env.default_params()
    steps = int(env.max_steps)
    bcq_cfg = BCQConfig()
    net = init_bcq(jax.random.PRNGKey(0), env.obs_dim, env.num_actions, bcq_cfg, env.obs_scale())
    beh = {
        "q": replicate_with_noise(jax.random.PRNGKey(1), net["q"], behaviors),
        "g": net["g"],
        "bcq": net["q"],
        "tau": jnp.asarray(bcq_cfg.tau, jnp.float32),
    }
    comm_loss = CommConfig().loss
    inputs = {"behaviors": beh, "comm_loss": jnp.asarray(comm_loss, jnp.float32)}
    init, run_chunk = make_mbmarl(env, params, SelectorConfig())
    run_chunk = jax.jit(run_chunk)
    keys = jax.random.split(jax.random.PRNGKey(2), episodes)
    carry = jax.jit(init)(jax.random.PRNGKey(3), inputs)
    jax.block_until_ready(run_chunk(carry, keys, inputs))
    t0 = time.perf_counter()
    jax.block_until_ready(run_chunk(carry, keys, inputs))
    full = time.perf_counter() - t0

    # Each agent holds a behavior of its own (as after the selectors' picks): every behavior
    # is evaluated on every step, as in training.
    picks = jnp.arange(agents, dtype=jnp.int32) % behaviors

    @jax.jit
    def inference(keys, beh):
        def episode(_, key):
            obs, state = env.reset(key, params)

            def body(c, k):
                obs, state = c
                a = behavior_actions(beh, picks, obs)
                obs, state, r, _, _ = env.step(k, state, a, params)
                return (obs, state), r.sum()

            return None, jax.lax.scan(body, (obs, state), jax.random.split(key, steps))[1].sum()

        return jax.lax.scan(episode, None, keys)[1]

    jax.block_until_ready(inference(keys, beh))
    t0 = time.perf_counter()
    jax.block_until_ready(inference(keys, beh))
    infer = time.perf_counter() - t0
    agent_steps = agents * steps * episodes
    return {
        "agent_steps_per_s": agent_steps / full,
        "env_steps_per_s": steps * episodes / full,
        "behavior_inference_agent_steps_per_s": agent_steps / infer,
        "selector_training_share": max(0.0, 1 - infer / full),
        "agents": agents,
        "episodes": episodes,
        "behaviors": behaviors,
        "comm_loss": comm_loss,
        "seconds": full,
        "inference_seconds": infer,
        "backend": jax.default_backend(),
    }


def main(argv=None) -> int:
    ap = ScriptParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=2, help="episodes per timed chunk")
    ap.add_argument("--field", help="field file (.csv, .npz, .nc); default: built-in plume")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)
    try:
        out = bench_online(args.agents, args.episodes, args.field)
    except MbmarlError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.json:
        print(json.dumps(out, default=float))
    else:
        table("online phase throughput", list(out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
