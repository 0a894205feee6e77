"""Online training throughput: agent-steps per second of every online learner, 1 and K seeds.

For each learner of the algorithm registry (MBMARL, MAAC, REINFORCE by default) and each seed
count, times one compiled chunk of ``--episodes`` full episodes of its ``run_chunk``, vmapped
over the seeds exactly as ``mbmarl run`` trains (environment, acting, communication, every
update), after a first call that compiles it. MBMARL's behaviors are R&ESN copies of an
untrained BCQ network (throughput does not depend on training). Beside them, the matmul
GFLOP/s of this machine in the same run, as a roofline: a 512 x 512 x 512 float32 product, and
the small [32, 256] x [256, 256] product that dominates the learners' updates.

Counted agent-steps are ``seeds x agents x max_steps x episodes`` (every step of the episode
scan). Run from a source checkout:

    python benchmarks/bench_online.py --json     # or: mbmarl bench online --json
    python benchmarks/bench_online.py --seeds 1 10 --algorithms mbmarl maac reinforce --json
    python benchmarks/bench_online.py --algorithms mbmarl --set mbmarl.batch_size=1  # a part's cost

Prints one JSON object ``{"results": [{"algorithm", "seeds", "agent_steps_per_s", ...}],
"matmul_gflops": ..., ...}`` with ``--json`` (a table otherwise); errors are one line on stderr
and exit code 2. Only the public registry and loop kit are used, so
``benchmarks/compare_revisions.py`` can run this same script against an older revision.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from mbmarl.cli.common import ScriptParser, log, run_script, table
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError


def matmul_gflops(m: int, k: int, n: int, repeats: int = 20) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (m, k), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (k, n), jnp.float32)
    f = jax.jit(lambda a, b: (a @ b).sum())
    jax.block_until_ready(f(a, b))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(a, b))
        best = min(best, time.perf_counter() - t0)
    return 2.0 * m * k * n / best / 1e9


def _inputs(algo, env, behaviors: int, comm_loss: float):
    """What the pipeline gives the learner for one seed: a ``RunInputs`` (a dict in the
    revisions before it, for compare_revisions.py)."""
    from mbmarl.algos.bcq import BCQConfig, init_bcq
    from mbmarl.algos.resn import replicate_with_noise
    from mbmarl.pipeline.behaviors import PLAIN

    inputs = {}
    if "behaviors" in algo.needs:
        cfg = BCQConfig()
        net = init_bcq(jax.random.PRNGKey(0), env.obs_dim, env.num_actions, cfg, env.obs_scale())
        inputs["behaviors"] = {
            "q": replicate_with_noise(jax.random.PRNGKey(1), net["q"], behaviors),
            "g": net["g"],
            PLAIN: net["q"],
            "tau": jnp.float32(cfg.tau),
        }
    if "comm" in algo.needs:
        inputs["comm_loss"] = jnp.float32(comm_loss)
    try:
        from mbmarl.core.inputs import RunInputs
    except ImportError:
        return inputs
    return RunInputs(**inputs)


def learner_configs(algorithms, sets) -> dict:
    """``{name: config}`` with ``--set NAME.FIELD=VALUE`` overrides (YAML values) applied."""
    from mbmarl.algos import registry
    from mbmarl.settings.config_files import build, merge, parse_override

    data = {name: {} for name in algorithms}
    for text in sets:
        path, value = parse_override(text)
        if len(path) < 2 or path[0] not in data:
            raise InputError(f"--set {text}: must name one of the benchmarked learners "
                              f"({', '.join(algorithms)}) then a field, e.g. mbmarl.batch_size=1")
        merge(data[path[0]], path[1:], value)
    return {n: build(registry.get(n).config, d, f"{n}.") for n, d in data.items()}


def bench_learner(name, env, seeds: int, episodes: int, behaviors=3, comm_loss=0.5,
                  config=None) -> dict:
    from mbmarl.algos import registry
    from mbmarl.core import loop

    algo = registry.get(name)
    if not algo.learns_online:
        raise InputError(f"{name} does not learn online")
    cfg = algo.config() if config is None else config
    init, run_chunk = algo.make_trainer(env, env.default_params(), cfg)
    one = _inputs(algo, env, behaviors, comm_loss)
    inputs = jax.tree_util.tree_map(lambda x: jnp.stack([x] * seeds), one)
    keys = jnp.stack([loop.phase_key(s, "online", name) for s in range(seeds)])
    k_init = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    carry = jax.jit(jax.vmap(init))(k_init, inputs)
    ep_keys = jax.vmap(lambda k: jax.random.split(k, episodes))(keys)
    # as the driver vmaps it (older revisions, without the named axis, as they did)
    step = jax.jit(jax.vmap(run_chunk, axis_name=getattr(loop, "SEED_AXIS", None)))
    t0 = time.perf_counter()
    jax.block_until_ready(step(carry, ep_keys, inputs))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(step(carry, ep_keys, inputs))
    seconds = time.perf_counter() - t0
    agent_steps = seeds * env.num_agents * int(env.max_steps) * episodes
    return {
        "algorithm": name,
        "seeds": seeds,
        "agent_steps_per_s": agent_steps / seconds,
        "seconds": seconds,
        "compile_seconds": compile_s,
    }


MAX_SEEDS = 4096  # seeds vmapped in one call (the GPU benchmark goes to 1000)


def check_sizes(configs: dict, seeds: int, agents: int, episodes: int, max_steps: int) -> None:
    """Refuse before any work a call too large for this machine (every learner's networks,
    buffers and episodes for all seeds at once, as ``mbmarl run`` estimates them) or of more
    agent-steps than the int32 counts of one seed could hold (hours of work)."""
    from mbmarl.algos import registry

    try:
        from mbmarl.settings import limits
    except ImportError:  # a revision before the estimates (compare_revisions.py)
        return
    dims = {"obs_dim": limits.OBS_DIM, "num_actions": limits.NUM_ACTIONS, "agents": agents,
            "steps": max_steps, "behaviors": 3}
    for name, cfg in configs.items():
        need = limits.trials_bytes(1, seeds, agents)  # the episodes run one after another
        if "comm" in registry.get(name).needs:
            need += seeds * limits.joint_input_bytes(agents)
        estimate = getattr(cfg, "memory_bytes", None)
        if estimate is not None:
            need += seeds * estimate(**dims)
        limits.check_memory(need, f"{name} with {seeds} seeds of {agents} agents")
    work = seeds * agents * max_steps * episodes
    if work >= limits.INT_LIMIT:
        raise InputError(f"--seeds {seeds} x --agents {agents} x --max-steps {max_steps} x "
                          f"--episodes {episodes} = {work} agent-steps in one timed call, "
                          f"more than the {limits.INT_LIMIT} allowed")


def bench_online(algorithms, seed_counts, agents=4, episodes=1, max_steps=MAX_STEPS, field=None,
                 sets=()):
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import resolve_field

    if agents < 1 or episodes < 1 or max_steps < 1 or min(seed_counts) < 1:
        raise InputError("--agents, --episodes, --max-steps and --seeds must be >= 1")
    if max(seed_counts) > MAX_SEEDS:
        raise InputError(f"--seeds {max(seed_counts)}: at most {MAX_SEEDS} seeds at once")
    configs = learner_configs(algorithms, sets)
    check_sizes(configs, max(seed_counts), agents, episodes, max_steps)
    env = PlumeEnv(resolve_field(field), agents, max_steps=max_steps)
    results = []
    for name in algorithms:
        for k in seed_counts:
            row = bench_learner(name, env, k, episodes, config=configs[name])
            log(f"{name}, {k} seeds: {row['agent_steps_per_s']:.0f} agent-steps/s")
            results.append(row)
    return {
        "results": results,
        "matmul_gflops": matmul_gflops(512, 512, 512),
        "small_matmul_gflops": matmul_gflops(32, 256, 256),
        "agents": agents,
        "episodes": episodes,
        "max_steps": max_steps,
        "backend": jax.default_backend(),
        **({"set": list(sets)} if sets else {}),
    }


def main(argv=None) -> int:
    from mbmarl.algos import registry

    online = [a.name for a in registry.algorithms() if a.learns_online]
    ap = ScriptParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithms", nargs="+", default=online, help="default: every online "
                    f"learner of the registry ({', '.join(online)})")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 10], help="seed counts")
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=1, help="episodes per timed chunk")
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS)
    ap.add_argument("--field", help="field file (.csv, .npz, .nc); default: built-in plume")
    ap.add_argument("--set", action="append", default=[], metavar="LEARNER.FIELD=VALUE",
                    help="override a learner's config (repeatable), e.g. mbmarl.batch_size=1")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)

    def human(out):
        rows = [
            (f"{r['algorithm']}, {r['seeds']} seeds", r["agent_steps_per_s"])
            for r in out["results"]
        ]
        rows += [
            ("matmul GFLOP/s (512^3)", out["matmul_gflops"]),
            ("matmul GFLOP/s (32x256x256)", out["small_matmul_gflops"]),
        ]
        table("online training, agent-steps per second", rows)

    return run_script(
        args,
        lambda: bench_online(
            args.algorithms, args.seeds, args.agents, args.episodes, args.max_steps, args.field,
            args.set,
        ),
        human,
    )


if __name__ == "__main__":
    raise SystemExit(main())
