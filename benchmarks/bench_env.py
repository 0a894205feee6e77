"""Plume environment throughput: agent-steps per second of ``PlumeEnv.step`` under ``lax.scan``.

Many agents step on one field for a fixed number of steps with actions drawn before timing, so
the number is the environment's own cost (nearest-point lookup, snap, reward), measured after
compilation; the best of ``--repeats`` timed runs is reported.

Run from a source checkout:

    python benchmarks/bench_env.py --json        # or: mbmarl bench env --json
    python benchmarks/bench_env.py --agents 256 --steps 100 --field my_field.nc

Prints one JSON object with ``--json`` (a table otherwise); errors are one line on stderr and
exit code 2.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.cli.common import ScriptParser, run_script, table
from mbmarl.support.errors import InputError

MAX_REPEATS = 100
BYTES_PER_AGENT_STEP = 24  # the drawn actions and their generator's temporaries (measured peak)


def check_sizes(agents: int, steps: int, repeats: int) -> None:
    """Refuse before any allocation what cannot run: an agent-step count the compiled code
    cannot index (int32) or whose actions and states this machine cannot hold."""
    from mbmarl.settings import limits

    if agents < 1 or steps < 1 or not 1 <= repeats <= MAX_REPEATS:
        raise InputError(f"--agents and --steps must be >= 1 and --repeats in "
                          f"[1, {MAX_REPEATS}], got {agents}, {steps} and {repeats}")
    need = BYTES_PER_AGENT_STEP * agents * steps + limits.trials_bytes(1, 1, agents)
    limits.check_memory(need, f"--agents {agents} x --steps {steps}")
    if agents * steps >= limits.INT_LIMIT:
        raise InputError(f"--agents {agents} x --steps {steps} = {agents * steps} agent-steps, "
                          f"more than the {limits.INT_LIMIT} allowed (the compiled code "
                          f"counts in int32)")


def bench_env(agents: int = 4096, steps: int = 1000, repeats: int = 3, field=None) -> dict:
    """Plume env steps under ``lax.scan`` with ``agents`` agents on one field (``None``: the
    built-in default field); ``agent_steps_per_s`` is from the fastest of ``repeats`` runs."""
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import resolve_field

    check_sizes(agents, steps, repeats)
    fld = resolve_field(field)
    try:
        env = PlumeEnv(fld, agents, max_steps=10**9)
    except InputError as exc:  # the step and range were the field's own, not a user's
        extent = [float(f"{x:.6g}") for x in fld.extent]
        raise InputError(f"field {fld.name!r} (spacing {fld.spacing:g}, extent {extent}) "
                          f"cannot be searched with its default step and detection range "
                          f"(bench env takes neither option): {exc}") from None
    params = env.default_params()
    actions = jax.random.randint(jax.random.PRNGKey(0), (steps, agents), 0, env.num_actions)
    key = jax.random.PRNGKey(1)

    @jax.jit
    def run(params, actions):
        _, state = env.reset(key, params)

        def body(carry, a):
            state, total = carry
            _, state, r, _, _ = env.step(key, state, a, params)
            return (state, total + r.sum()), None

        (state, total), _ = jax.lax.scan(body, (state, jnp.zeros(())), actions)
        return total, state.agent

    jax.block_until_ready(run(params, actions))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(params, actions))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "agent_steps_per_s": agents * steps / best,
        "agents": agents,
        "steps": steps,
        "seconds": best,
        "backend": jax.default_backend(),
        "points": int(params.conc.shape[0]),
        "repeats_s": np.round(times, 4).tolist(),
    }


def main(argv=None) -> int:
    ap = ScriptParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--field", help="field file (.csv, .npz, .nc); default: built-in plume")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)
    return run_script(
        args,
        lambda: bench_env(args.agents, args.steps, args.repeats, args.field),
        lambda out: table("plume env step throughput", list(out.items())),
    )


if __name__ == "__main__":
    raise SystemExit(main())
