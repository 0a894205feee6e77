"""Our compiled JAX discrete BCQ against d3rlpy's DiscreteBCQ: updates per second and the
evaluated return of both, one row per batch size.

Needs d3rlpy and torch (the optional ``bench`` extra), which live in their own virtualenv
``.venv-bench`` (d3rlpy pins an older gymnasium than the core). From a source checkout:

    make bench-bcq                                # creates .venv-bench, runs with --json
    .venv-bench/bin/python benchmarks/bench_bcq.py --json
    .venv-bench/bin/mbmarl bench bcq --batch-sizes 32 --updates 2000 --transitions 20000

Prints a JSON list of rows (one per batch size) with ``--json``, a table per batch size
otherwise; progress goes to stderr; errors are one line on stderr and exit code 2. The default
(20,000 updates, 200,000 transitions, batch sizes 32 and 256) takes a while on CPU.

Both learners see the same data set (collected once, on the default plume env with 4 agents,
by our DQN collector), the same network, the same initial weights, the same hyperparameters and
the same number of updates, in the same process; then both greedy policies are evaluated by the
same compiled rollout with the same keys.

What is matched, and how (d3rlpy 2.x ``DiscreteBCQConfig`` against our :class:`BCQConfig`):

- network: ``VectorEncoderFactory(hidden_units=[256])`` (Linear -> ReLU) and d3rlpy's mean Q
  head (a Linear on the 256 features) is our ``in -> 256 -> ReLU -> A`` MLP;
  ``share_encoder=False`` because our imitator G is a separate network. d3rlpy's modules are
  loaded with our initial weights (target synced), so both start from the same function;
- Adam, learning rate 1e-3 (torch and optax defaults: betas 0.9/0.999, eps 1e-8), gamma 0.99,
  ``action_flexibility`` = tau = 0.3, target network loaded after updates 100, 200, ... (d3rlpy's
  step counter starts at 1 so that its ``grad_step % 100 == 0`` falls on the same updates);
- target: d3rlpy's BCQ is double-DQN style (argmax of Q over the admitted actions, evaluated by
  the target) = our ``target="double"``; d3rlpy uses a Huber TD loss (delta 1) = our
  ``huber=True``; the imitator regularizer is off on both sides (``beta`` = ``logit_reg`` = 0):
  the two differ in form, d3rlpy's ``beta`` (default 0.5) multiplies the mean squared
  *normalized* logits (torch's ``Categorical.logits`` are log-probabilities), ours the mean
  squared raw logits, so no pair of nonzero coefficients is the same maths. With these
  settings one update from the same weights on the same batch gives the same parameters on
  both sides (float32 rounding, ~3e-8);
- observations: ours divide by ``env.obs_scale()`` inside the network; d3rlpy is given the
  observations already divided by the same scale (no observation scaler), so the functions are
  identical;
- data: d3rlpy's episodes are our agent-episodes (rows sorted by (episode, agent, step), each
  ending with a terminal or a truncation). d3rlpy drops the last step of a timed-out episode
  (it only stores observations, so that step has no next observation); we append the final
  ``next_obs`` as one extra observation row to every truncated agent-episode, so d3rlpy holds
  exactly our transitions (checked: its transition count equals our row count);
- updates: exactly ``updates`` for both. Ours runs the production ``train_epoch`` (one compiled
  ``lax.scan`` over shuffled batches of the whole data set) for as many full epochs as fit, then
  once more on a random subset giving the remaining updates; both executables are compiled
  ahead of time, so compilation is not timed. d3rlpy runs the loop of ``fit`` without its
  logger, progress bar, evaluators or model saving: ``sample_transition_batch`` then ``update``.
  ``d3rlpy_updates_per_s`` times only the ``update`` calls (the data sampling of d3rlpy's
  replay buffer, a per-transition Python loop, is left out, while ours includes its sampling):
  the ratio is a lower bound; ``d3rlpy_fit_loop_updates_per_s`` includes its sampling.

Differences left: ours samples batches without replacement within an epoch, d3rlpy with
replacement (from its own numpy generator), so the two see different batches; d3rlpy admits
an action when the ratio is > tau, ours when >= tau (a measure-zero difference).
The greedy rules are otherwise the same; ``d3rlpy_export_agreement`` is the fraction of test
states where d3rlpy's own ``predict`` agrees with our ``bcq_act`` on the exported weights.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.cli.common import ScriptParser, log, run_script, table
from mbmarl.errors import MbmarlError

TORCH_THREADS = 2
LOGIT_REG = 0.0  # see the module docstring: the two regularizers differ in form
TARGET_EVERY = 100
TAU = 0.3
LR = 1e-3
GAMMA = 0.99
HIDDEN = 256


def _say(progress, msg: str):
    if progress:
        progress(msg)


def collect_bench_dataset(env, transitions: int, seed: int = 0, progress=None):
    """DQN-collected data set of at least ``transitions`` rows (all whole agent-episodes).

    The number of rows per episode falls as the DQN learns to find the source, so the episode
    count is raised until the data set is large enough."""
    from mbmarl.algos.dqn import DQNConfig, collect

    episodes = max(10, math.ceil(2 * transitions / (env.num_agents * env.max_steps)))
    for _ in range(20):
        t0 = time.perf_counter()
        ds, _ = collect(env, DQNConfig(episodes=episodes, policy="dqn"), seed=seed)
        _say(
            progress,
            f"collected {len(ds)} transitions in {episodes} DQN episodes "
            f"({time.perf_counter() - t0:.1f} s)",
        )
        if len(ds) >= transitions:
            return ds, episodes
        episodes = math.ceil(episodes * max(1.2, 1.2 * transitions / max(len(ds), 1)))
    raise MbmarlError(f"could not collect {transitions} transitions")


def _d3rlpy_arrays(ds, obs_scale):
    """Our rows as d3rlpy episode arrays: an extra observation row after every truncation."""
    obs = ds["obs"] / obs_scale
    ends = ds["terminals"] | ds["truncations"]
    if not ends[-1]:
        raise MbmarlError("the data set's last agent-episode has no end")
    trunc = np.flatnonzero(ds["truncations"] & ~ds["terminals"])
    at = trunc + 1
    observations = np.insert(obs, at, ds["next_obs"][trunc] / obs_scale, axis=0)
    actions = np.insert(ds["actions"].astype(np.int64), at, 0)
    rewards = np.insert(ds["rewards"].astype(np.float32), at, 0.0)
    terminals = np.insert(ds["terminals"].astype(np.float32), at, 0.0)
    timeouts = np.zeros(len(ds), np.float32)
    timeouts = np.insert(timeouts, at, 1.0)
    return observations.astype(np.float32), actions, rewards, terminals, timeouts


def _linears(module, torch):
    """The (Linear, ReLU) encoder and Linear head of a d3rlpy Q function or imitator."""
    layers = list(module._encoder._layers)
    ok = (
        len(layers) == 2
        and isinstance(layers[0], torch.nn.Linear)
        and isinstance(layers[1], torch.nn.ReLU)
        and isinstance(module._fc, torch.nn.Linear)
    )
    if not ok:
        raise MbmarlError(f"unexpected d3rlpy network {module}: not Linear -> ReLU -> Linear")
    return layers[0], module._fc


def _load_ours(module, mlp, torch):
    with torch.no_grad():
        for lin, layer in zip(_linears(module, torch), mlp["layers"], strict=True):
            lin.weight.copy_(torch.from_numpy(np.asarray(layer["w"]).T.copy()))
            lin.bias.copy_(torch.from_numpy(np.asarray(layer["b"]).copy()))


def _export(module, obs_scale, torch):
    layers = [
        {
            "w": jnp.asarray(lin.weight.detach().cpu().numpy().T),
            "b": jnp.asarray(lin.bias.detach().cpu().numpy()),
        }
        for lin in _linears(module, torch)
    ]
    return {"scale": jnp.asarray(obs_scale, jnp.float32), "layers": layers}


def _our_config(batch_size):
    from mbmarl.algos.bcq import BCQConfig

    return BCQConfig(
        hidden=(HIDDEN,),
        lr=LR,
        gamma=GAMMA,
        tau=TAU,
        batch_size=batch_size,
        target_every=TARGET_EVERY,
        target="double",
        huber=True,
        logit_reg=LOGIT_REG,
    )


def _train_ours(cfg, params0, data, updates, key):
    """Exactly ``updates`` updates with the production epoch trainer; returns (qs, seconds)."""
    from mbmarl.algos.bcq import make_bcq_trainer

    init, train_epoch = make_bcq_trainer(cfg)
    n = int(data.action.shape[0])
    per_epoch = n // cfg.batch_size
    if per_epoch < 1:
        raise MbmarlError(f"data set of {n} transitions is smaller than one batch")
    full, rest = divmod(updates, per_epoch)
    k_sub, k_epochs = jax.random.split(key)
    keys = jax.random.split(k_epochs, full + 1)
    qs = init(params0)
    plan = [(data, keys[i]) for i in range(full)]
    if rest:
        idx = jax.random.permutation(k_sub, n)[: rest * cfg.batch_size]
        plan.append((jax.tree_util.tree_map(lambda x: x[idx], data), keys[full]))
    compiled = {}
    for d, k in plan:  # compile ahead of time, one executable per data shape
        shape = d.action.shape
        if shape not in compiled:
            compiled[shape] = train_epoch.lower(qs, d, k).compile()
    jax.block_until_ready(plan)
    t0 = time.perf_counter()
    for d, k in plan:
        qs, _ = compiled[d.action.shape](qs, d, k)
    jax.block_until_ready(qs)
    seconds = time.perf_counter() - t0
    if int(qs.updates) != updates:
        raise MbmarlError(f"ours ran {int(qs.updates)} updates, not {updates}")
    return qs, seconds


def _d3rlpy_algo(d3rlpy, batch_size):
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.models.q_functions import MeanQFunctionFactory
    from d3rlpy.optimizers import AdamFactory

    return d3rlpy.algos.DiscreteBCQConfig(
        learning_rate=LR,
        optim_factory=AdamFactory(),
        encoder_factory=VectorEncoderFactory(hidden_units=[HIDDEN]),
        q_func_factory=MeanQFunctionFactory(),
        batch_size=batch_size,
        gamma=GAMMA,
        n_critics=1,
        action_flexibility=TAU,
        beta=LOGIT_REG,
        target_update_interval=TARGET_EVERY,
        share_encoder=False,
        compile_graph=False,
    ).create(device="cpu:0")


def _train_d3rlpy(algo, dataset, batch_size, updates):
    """The loop of d3rlpy's ``fit`` without logging; (update-only s, whole-loop s, last loss)."""
    t_update = 0.0
    loss = {}
    t0 = time.perf_counter()
    for _ in range(updates):
        batch = dataset.sample_transition_batch(batch_size)
        t1 = time.perf_counter()
        loss = algo.update(batch)
        t_update += time.perf_counter() - t1
    return t_update, time.perf_counter() - t0, loss


def bench_bcq(
    batch_sizes=(32, 256),
    updates: int = 20000,
    transitions: int = 200_000,
    seed=0,
    eval_episodes=20,
    progress=None,
    torch_threads: int = TORCH_THREADS,
) -> list[dict]:
    """Updates/s and evaluated mean return of our BCQ and d3rlpy's, one dict per batch size.

    ``torch_threads`` (default 2, the machine's cores) is torch's intra-op thread count. On a
    loaded machine torch's OpenMP threads wait on each other and 2 threads can be many times
    slower than 1 for these small networks: compare ``loadavg_1min`` and try 1."""
    if updates < 1 or transitions < 1 or eval_episodes < 1 or torch_threads < 1:
        raise MbmarlError("updates, transitions, eval_episodes and torch_threads must be >= 1")
    try:
        with contextlib.redirect_stdout(sys.stderr):
            import d3rlpy
            import torch
    except ImportError as e:
        raise MbmarlError(
            "d3rlpy is not installed: run `make bench-bcq` (the 'bench' extra in .venv-bench)"
        ) from e
    from mbmarl.algos.bcq import bcq_act, dataset_transitions, init_bcq
    from mbmarl.algos.behavior_filter import evaluate_pool, sample_test_states
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.fields import default_field

    t_start = time.perf_counter()
    torch.set_num_threads(int(torch_threads))
    load_start = os.getloadavg()[0]
    env = PlumeEnv(default_field(), num_agents=4)
    env_params = env.default_params()
    obs_scale = env.obs_scale()
    ds, episodes = collect_bench_dataset(env, transitions, seed, progress)
    data = dataset_transitions(ds)

    with contextlib.redirect_stdout(sys.stderr):  # d3rlpy logs to stdout; keep it for --json
        d3rlpy.seed(seed)
        dataset = d3rlpy.dataset.MDPDataset(
            *_d3rlpy_arrays(ds, obs_scale),
            action_space=d3rlpy.ActionSpace.DISCRETE,
            action_size=env.num_actions,
        )
    if dataset.transition_count != len(ds):
        raise MbmarlError(f"d3rlpy sees {dataset.transition_count} transitions, ours {len(ds)}")

    key = jax.random.PRNGKey(seed)
    k_init, k_train, k_eval, k_states = jax.random.split(key, 4)
    states = sample_test_states(env, env_params, k_states, 4096)
    results = []
    for bs in batch_sizes:
        bs = int(bs)
        cfg = _our_config(bs)
        params0 = init_bcq(k_init, env.obs_dim, env.num_actions, cfg, obs_scale)

        _say(progress, f"batch {bs}: ours, {updates} updates")
        qs, ours_s = _train_ours(cfg, params0, data, updates, k_train)
        ours_eval = evaluate_pool(
            env,
            env_params,
            jax.tree_util.tree_map(lambda x: x[None], qs.params["q"]),
            qs.params["g"],
            TAU,
            k_eval,
            eval_episodes,
        )

        _say(
            progress,
            f"batch {bs}: d3rlpy, {updates} updates (ours {updates / ours_s:.0f} updates/s)",
        )
        with contextlib.redirect_stdout(sys.stderr):
            warm = _d3rlpy_algo(d3rlpy, bs)  # a throwaway model pays torch's first-call costs
            warm.build_with_dataset(dataset)
            _train_d3rlpy(warm, dataset, bs, 20)
            d3rlpy.seed(seed)
            algo = _d3rlpy_algo(d3rlpy, bs)
            algo.build_with_dataset(dataset)
            mods = algo.impl._modules
            _load_ours(mods.q_funcs[0], params0["q"], torch)
            _load_ours(mods.imitator, params0["g"], torch)
            algo.impl.update_target()
            algo.set_grad_step(1)  # d3rlpy syncs when grad_step % 100 == 0: after 100, 200, ...
            d3_update_s, d3_loop_s, d3_loss = _train_d3rlpy(algo, dataset, bs, updates)
            d3_q = _export(mods.q_funcs[0], obs_scale, torch)
            d3_g = _export(mods.imitator, obs_scale, torch)
            d3_actions = algo.predict(np.asarray(states) / obs_scale)
        agree = float(np.mean(np.asarray(bcq_act(d3_q, d3_g, states, TAU)) == d3_actions))
        d3_eval = evaluate_pool(
            env,
            env_params,
            jax.tree_util.tree_map(lambda x: x[None], d3_q),
            d3_g,
            TAU,
            k_eval,
            eval_episodes,
        )

        ours_ups, d3_ups = updates / ours_s, updates / d3_update_s
        row = {
            "batch_size": bs,
            "ours_updates_per_s": ours_ups,
            "d3rlpy_updates_per_s": d3_ups,
            "ratio": ours_ups / d3_ups,
            "ours_return": float(ours_eval[0].mean()),
            "d3rlpy_return": float(d3_eval[0].mean()),
            "ours_success": float(ours_eval[1].mean()),
            "d3rlpy_success": float(d3_eval[1].mean()),
            "d3rlpy_fit_loop_updates_per_s": updates / d3_loop_s,
            "ratio_fit_loop": ours_ups / (updates / d3_loop_s),
            "ours_seconds": ours_s,
            "d3rlpy_seconds": d3_update_s,
            "d3rlpy_fit_loop_seconds": d3_loop_s,
            "d3rlpy_last_loss": {k: float(v) for k, v in d3_loss.items()},
            "d3rlpy_export_agreement": agree,
            "updates": updates,
            "transitions": len(ds),
            "collect_episodes": episodes,
            "data_mean_return": float(ds.meta["mean_return"]),
            "tau": TAU,
            "target_every": TARGET_EVERY,
            "logit_reg": LOGIT_REG,
            "eval_episodes": eval_episodes,
            "d3rlpy_version": d3rlpy.__version__,
            "torch_version": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "jax_backend": jax.default_backend(),
            "loadavg_1min": os.getloadavg()[0],
            "cpu_count": os.cpu_count(),
        }
        results.append(row)
        _say(
            progress,
            f"batch {bs}: ours {ours_ups:.0f}/s return {row['ours_return']:.1f}; "
            f"d3rlpy {d3_ups:.0f}/s return {row['d3rlpy_return']:.1f}; "
            f"ratio {row['ratio']:.1f}",
        )
    total = time.perf_counter() - t_start
    for row in results:
        row["total_seconds"] = total
        row["loadavg_1min_start"] = load_start
    return results


def main(argv=None) -> int:
    ap = ScriptParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    ap.add_argument("--updates", type=int, default=20000, help="updates per learner")
    ap.add_argument("--transitions", type=int, default=200_000, help="data set size (at least)")
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--torch-threads", type=int, default=TORCH_THREADS, help="torch intra-op threads"
    )
    ap.add_argument("--json", action="store_true", help="print a JSON list of rows on stdout")
    args = ap.parse_args(argv)
    if any(b < 1 for b in args.batch_sizes):
        ap.error("--batch-sizes must be >= 1")

    def human(rows):
        for row in rows:
            table(f"BCQ, batch {row['batch_size']}: ours vs d3rlpy", list(row.items()))

    def compute():
        return bench_bcq(
            tuple(args.batch_sizes),
            args.updates,
            args.transitions,
            args.seed,
            args.eval_episodes,
            progress=log,
            torch_threads=args.torch_threads,
        )

    return run_script(args, compute, human)


if __name__ == "__main__":
    raise SystemExit(main())
