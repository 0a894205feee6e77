"""Our compiled JAX discrete BCQ against d3rlpy's DiscreteBCQ, update-only and end to end.

Updates per second and the evaluated return of both, one row per batch size.

Needs d3rlpy and torch (the optional ``bench`` extra), which live in their own virtualenv
``.venv-bench`` (d3rlpy pins an older gymnasium than the core). From a source checkout:

    make bench-bcq                                # creates .venv-bench, runs with --json
    .venv-bench/bin/python benchmarks/bench_bcq.py --json
    .venv-bench/bin/mbmarl bench bcq --batch-sizes 32 --updates 2000 --transitions 20000
    .venv/bin/python benchmarks/bench_bcq.py --ours-only --json   # no d3rlpy: our side only

Prints a JSON list of rows (one per batch size) with ``--json``, a table per batch size
otherwise; progress goes to stderr; errors are one line on stderr and exit code 2. The default
(20,000 updates, 200,000 transitions, batch sizes 32 and 256) takes a while on CPU.

Two measurements per batch size, each with its own freshly trained pair of policies:

- **update-only** (``ours_updates_per_s``, ``d3rlpy_updates_per_s``, ``update_ratio``):
  exactly ``updates`` updates. Ours runs the production ``train_epoch`` (one compiled
  ``lax.scan`` over shuffled batches of the whole data set, sampling included) for as many full
  epochs as fit, then once more on a random subset giving the remaining updates; both
  executables are compiled ahead of time, so compilation is not timed. d3rlpy runs the loop of
  ``fit`` without its logger: ``sample_transition_batch`` then ``update``, and only the
  ``update`` calls are timed (its replay buffer's sampling, a per-transition Python loop, is
  left out; ``d3rlpy_fit_loop_updates_per_s`` is the same loop with its sampling).
- **end to end** (``*_end_to_end_*``, ``end_to_end_ratio``): each library's training entry as a
  user calls it, sampling and every per-epoch cost included, for the same number of updates,
  ``end_to_end_epochs`` x ``end_to_end_updates_per_epoch`` (= ``len(data) // batch``; by
  default the whole number of epochs nearest to ``updates``). Ours is
  :func:`mbmarl.pipeline.offline.train_offline` (Algorithm 1 with a pool of one, so its R&ESN and
  filter work is negligible): the clock runs from the call until its last training epoch has
  reported (its filter and evaluation after training are not timed), cold (its epoch trainer
  made anew, so tracing and compiling it is timed, as in a fresh ``mbmarl offline``) and again
  warm (``ours_end_to_end_warm_seconds``, ``end_to_end_ratio_warm``).
  d3rlpy's is ``algo.fit(dataset, n_steps, n_steps_per_epoch=len(data) // batch)`` with its
  ``NoopAdapterFactory`` logger and ``show_progress=False`` (no files, no progress bar: the
  cheapest ``fit``), after a throwaway model has paid torch's first-call costs; building its
  ``MDPDataset`` is not in it (``d3rlpy_dataset_seconds``), our host-to-device copy of the
  data set is.
  ``end_to_end_ratio`` = d3rlpy's seconds / ours (cold).

Both learners see the same data set (collected once, on the default plume env with 4 agents,
by our DQN collector), the same network, the same initial weights (those ``train_offline``
draws for ``--seed``: checked, its ``init_bcq`` call is observed and must equal what d3rlpy is
loaded with), the same hyperparameters and the same number of updates, in the same process;
then all four greedy policies are evaluated by the same compiled rollout with the same keys.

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
  exactly our transitions (checked: its transition count equals our row count).

Differences left: ours samples batches without replacement within an epoch, d3rlpy with
replacement (from its own numpy generator), so the two see different batches; d3rlpy admits
an action when the ratio is > tau, ours when >= tau (a measure-zero difference).
The greedy rules are otherwise the same; ``d3rlpy_export_agreement`` is the fraction of test
states where d3rlpy's own ``predict`` agrees with our ``bcq_act`` on the exported weights.
With ``--ours-only`` (or where d3rlpy is missing, as on a GPU machine: ``benchmarks/gpu.sh``)
only our side runs and every d3rlpy figure and ratio is ``null``.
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
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError

# torch intra-op threads. 1, not the machine's 2 cores: on this shared 2-core machine, while
# anything else runs, torch's OpenMP threads spin-wait on each other and 2 threads collapse
# (measured at loadavg 3.9: 10 vs 420 d3rlpy updates/s at batch 32, 5 vs 250 at 256).
TORCH_THREADS = 1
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
    raise InputError(f"could not collect {transitions} transitions")


def _d3rlpy_arrays(ds, obs_scale):
    """Our rows as d3rlpy episode arrays: an extra observation row after every truncation."""
    obs = ds["obs"] / obs_scale
    ends = ds["terminals"] | ds["truncations"]
    if not ends[-1]:
        raise InputError("the data set's last agent-episode has no end")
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
        raise InputError(f"unexpected d3rlpy network {module}: not Linear -> ReLU -> Linear")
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
        raise InputError(f"data set of {n} transitions is smaller than one batch")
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
        raise InputError(f"ours ran {int(qs.updates)} updates, not {updates}")
    return qs, seconds


def _offline_config(cfg, epochs: int):
    """``train_offline`` with a pool of one: BCQ epochs, one R&ESN copy, a trivial filter."""
    from mbmarl.pipeline.offline import OfflineConfig

    return OfflineConfig(
        bcq=cfg,
        behaviors=1,
        resn_every=1,
        replicas=1,
        pool_size=1,
        eval_episodes=1,
        bcq_eval_episodes=1,
        test_states=16,
        epochs=epochs,
    )


def _offline_init(ds, cfg, seed):
    """The initial weights ``train_offline`` draws for ``seed`` (its ``k_init``)."""
    from mbmarl.algos.bcq import init_bcq
    from mbmarl.core import loop

    k_init = jax.random.split(loop.phase_key(seed, "offline"), 6)[0]
    return init_bcq(k_init, ds.obs_dim, ds.num_actions, cfg, ds.obs_scale)


def _same_tree(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


def _train_offline_timed(ds, env, ocfg, seed, params0, cold: bool):
    """``train_offline`` as a user calls it: (BehaviorSet, seconds to its last training epoch,
    seconds to its first). ``cold``: its epoch trainer is made anew (its compilation timed)."""
    import mbmarl.pipeline.offline as off
    from mbmarl.algos.bcq import make_bcq_trainer

    marks: dict[int, float] = {}
    seen = []
    real_init = off.init_bcq

    def spy_init(*a, **k):  # observe (not change) the initial weights train_offline draws
        p = real_init(*a, **k)
        seen.append(p)
        return p

    def progress(stage, done, total, info):
        if stage == "train":
            marks[done] = time.perf_counter()

    if cold:  # a new jitted epoch trainer: train_offline traces and compiles it in the timing
        make_bcq_trainer.cache_clear()
    off.init_bcq = spy_init
    try:
        t0 = time.perf_counter()
        bset = off.train_offline(ds, env, ocfg, progress=progress, seed=seed)
    finally:
        off.init_bcq = real_init
    epochs = ocfg.total_epochs
    if len(seen) != 1 or not _same_tree(seen[0], params0):
        raise InputError("train_offline did not start from the weights given to d3rlpy")
    if sorted(marks) != list(range(1, epochs + 1)):
        raise InputError(f"train_offline reported epochs {sorted(marks)}, not 1..{epochs}")
    return bset, marks[epochs] - t0, marks[1] - t0


def _d3rlpy_algo(d3rlpy, batch_size, device):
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
    ).create(device=device)


def _d3rlpy_from(d3rlpy, torch, dataset, batch_size, params0, seed, device):
    """A d3rlpy DiscreteBCQ built on ``dataset`` holding our initial weights."""
    d3rlpy.seed(seed)
    algo = _d3rlpy_algo(d3rlpy, batch_size, device)
    algo.build_with_dataset(dataset)
    mods = algo.impl._modules
    _load_ours(mods.q_funcs[0], params0["q"], torch)
    _load_ours(mods.imitator, params0["g"], torch)
    algo.impl.update_target()
    algo.set_grad_step(1)  # d3rlpy syncs when grad_step % 100 == 0: after 100, 200, ...
    return algo


def _d3rlpy_policy(algo, obs_scale, torch):
    mods = algo.impl._modules
    return _export(mods.q_funcs[0], obs_scale, torch), _export(mods.imitator, obs_scale, torch)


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


def _fit_d3rlpy(d3rlpy, algo, dataset, epochs, per_epoch):
    """d3rlpy's own ``fit`` (no log files, no progress bar); (seconds, updates run)."""
    from d3rlpy.logging import NoopAdapterFactory

    start = algo.grad_step
    t0 = time.perf_counter()
    algo.fit(
        dataset,
        n_steps=epochs * per_epoch,
        n_steps_per_epoch=per_epoch,
        experiment_name="mbmarl_bench_bcq",
        with_timestamp=False,
        logger_adapter=NoopAdapterFactory(),
        show_progress=False,
    )
    return time.perf_counter() - t0, algo.grad_step - start


def _d3rlpy_device(torch, want: str) -> str:
    if want != "auto":
        return want
    return "cuda:0" if torch.cuda.is_available() else "cpu:0"


def _ratio(a, b):
    return None if a is None or b is None else a / b


def bench_bcq(
    batch_sizes=(32, 256),
    updates: int = 20000,
    transitions: int = 200_000,
    seed=0,
    eval_episodes=20,
    progress=None,
    torch_threads: int = TORCH_THREADS,
    ours_only: bool = False,
    max_steps: int = MAX_STEPS,
    epochs: int | None = None,
    d3rlpy_device: str = "auto",
) -> list[dict]:
    """Update-only and end-to-end updates/s and the evaluated mean returns of our BCQ and
    d3rlpy's, one dict per batch size (d3rlpy's figures ``None`` with ``ours_only``).

    ``torch_threads`` (default 1) is torch's intra-op thread count. On a loaded machine torch's
    OpenMP threads wait on each other and 2 threads can be 40x slower than 1 for these small
    networks; on a quiet one 2 may be a little faster at batch 256 (compare ``loadavg_1min``).
    ``epochs``:
    end-to-end epochs (default: the whole number nearest to ``updates`` / updates per epoch)."""
    if min(updates, transitions, eval_episodes, torch_threads, max_steps) < 1:
        raise InputError(
            "updates, transitions, eval_episodes, torch_threads and max_steps must be >= 1"
        )
    if epochs is not None and epochs < 1:
        raise InputError("epochs must be >= 1")
    d3rlpy = torch = device = None
    if not ours_only:
        try:
            with contextlib.redirect_stdout(sys.stderr):
                import d3rlpy
                import torch
        except ImportError as e:
            raise InputError(
                "d3rlpy is not installed: run `make bench-bcq` (the 'bench' extra in "
                ".venv-bench), or pass --ours-only"
            ) from e
    from mbmarl.algos.bcq import bcq_act, dataset_transitions
    from mbmarl.algos.behavior_filter import evaluate_pool, sample_test_states
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.fields import default_field

    t_start = time.perf_counter()
    if torch is not None:
        torch.set_num_threads(int(torch_threads))
        device = _d3rlpy_device(torch, d3rlpy_device)
    load_start = os.getloadavg()[0]
    env = PlumeEnv(default_field(), num_agents=4, max_steps=max_steps)
    env_params = env.default_params()
    obs_scale = env.obs_scale()
    ds, episodes = collect_bench_dataset(env, transitions, seed, progress)
    data = dataset_transitions(ds)
    n = len(ds)

    dataset = d3_dataset_s = None
    if d3rlpy is not None:
        with contextlib.redirect_stdout(sys.stderr):  # d3rlpy logs to stdout; keep it for --json
            d3rlpy.seed(seed)
            t0 = time.perf_counter()
            dataset = d3rlpy.dataset.MDPDataset(
                *_d3rlpy_arrays(ds, obs_scale),
                action_space=d3rlpy.ActionSpace.DISCRETE,
                action_size=env.num_actions,
            )
            d3_dataset_s = time.perf_counter() - t0
        if dataset.transition_count != n:
            raise InputError(f"d3rlpy sees {dataset.transition_count} transitions, ours {n}")

    key = jax.random.PRNGKey(seed)
    _, k_train, k_eval, k_states = jax.random.split(key, 4)
    states = sample_test_states(env, env_params, k_states, 4096)

    def evaluate(q, g):
        ret, success, _ = evaluate_pool(
            env,
            env_params,
            jax.tree_util.tree_map(lambda x: x[None], q),
            g,
            TAU,
            k_eval,
            eval_episodes,
        )
        return float(ret.mean()), float(success.mean())

    results = []
    for bs in batch_sizes:
        bs = int(bs)
        cfg = _our_config(bs)
        params0 = _offline_init(ds, cfg, seed)
        per_epoch = n // bs
        if per_epoch < 1:
            raise InputError(f"data set of {n} transitions is smaller than one batch of {bs}")
        e2e_epochs = epochs if epochs is not None else max(1, round(updates / per_epoch))
        e2e_updates = e2e_epochs * per_epoch

        # --- update-only ---------------------------------------------------------------
        _say(progress, f"batch {bs}: ours, {updates} updates (update-only)")
        qs, ours_s = _train_ours(cfg, params0, data, updates, k_train)
        ours_ret, ours_succ = evaluate(qs.params["q"], qs.params["g"])
        ours_ups = updates / ours_s
        d3 = {}
        if d3rlpy is not None:
            _say(
                progress,
                f"batch {bs}: d3rlpy, {updates} updates (update-only; ours {ours_ups:.0f}/s)",
            )
            with contextlib.redirect_stdout(sys.stderr):
                warm = _d3rlpy_algo(d3rlpy, bs, device)  # pays torch's first-call costs
                warm.build_with_dataset(dataset)
                _train_d3rlpy(warm, dataset, bs, 20)
                algo = _d3rlpy_from(d3rlpy, torch, dataset, bs, params0, seed, device)
                d3_update_s, d3_loop_s, d3_loss = _train_d3rlpy(algo, dataset, bs, updates)
                d3_q, d3_g = _d3rlpy_policy(algo, obs_scale, torch)
                d3_actions = algo.predict(np.asarray(states) / obs_scale)
            agree = float(np.mean(np.asarray(bcq_act(d3_q, d3_g, states, TAU)) == d3_actions))
            d3_ret, d3_succ = evaluate(d3_q, d3_g)
            d3.update(
                d3rlpy_updates_per_s=updates / d3_update_s,
                d3rlpy_update_seconds=d3_update_s,
                d3rlpy_fit_loop_updates_per_s=updates / d3_loop_s,
                d3rlpy_fit_loop_seconds=d3_loop_s,
                d3rlpy_return=d3_ret,
                d3rlpy_success=d3_succ,
                d3rlpy_last_loss={k: float(v) for k, v in d3_loss.items()},
                d3rlpy_export_agreement=agree,
            )

        # --- end to end ----------------------------------------------------------------
        ocfg = _offline_config(cfg, e2e_epochs)
        _say(progress, f"batch {bs}: ours end to end, train_offline {e2e_epochs} epochs cold")
        bset, e2e_s, e2e_first = _train_offline_timed(ds, env, ocfg, seed, params0, cold=True)
        _say(progress, f"batch {bs}: ours end to end, warm ({e2e_s:.2f} s cold)")
        bset_w, e2e_warm_s, _ = _train_offline_timed(ds, env, ocfg, seed, params0, cold=False)
        e2e_ret, e2e_succ = evaluate(bset.bcq, bset.g)
        if d3rlpy is not None:
            _say(progress, f"batch {bs}: d3rlpy fit, {e2e_updates} updates")
            with contextlib.redirect_stdout(sys.stderr):
                algo = _d3rlpy_from(d3rlpy, torch, dataset, bs, params0, seed, device)
                d3_e2e_s, d3_e2e_updates = _fit_d3rlpy(d3rlpy, algo, dataset, e2e_epochs, per_epoch)
                d3e_q, d3e_g = _d3rlpy_policy(algo, obs_scale, torch)
            if d3_e2e_updates != e2e_updates:
                raise InputError(f"d3rlpy's fit ran {d3_e2e_updates} updates, not {e2e_updates}")
            d3e_ret, d3e_succ = evaluate(d3e_q, d3e_g)
            d3.update(
                d3rlpy_end_to_end_seconds=d3_e2e_s,
                d3rlpy_end_to_end_updates_per_s=e2e_updates / d3_e2e_s,
                d3rlpy_end_to_end_return=d3e_ret,
                d3rlpy_end_to_end_success=d3e_succ,
            )

        row = {
            "batch_size": bs,
            "update_ratio": _ratio(ours_ups, d3.get("d3rlpy_updates_per_s")),
            "end_to_end_ratio": _ratio(d3.get("d3rlpy_end_to_end_seconds"), e2e_s),
            "end_to_end_ratio_warm": _ratio(d3.get("d3rlpy_end_to_end_seconds"), e2e_warm_s),
            "ratio_fit_loop": _ratio(ours_ups, d3.get("d3rlpy_fit_loop_updates_per_s")),
            # update-only
            "updates": updates,
            "ours_updates_per_s": ours_ups,
            "ours_update_seconds": ours_s,
            "d3rlpy_updates_per_s": None,
            "d3rlpy_update_seconds": None,
            "d3rlpy_fit_loop_updates_per_s": None,
            "d3rlpy_fit_loop_seconds": None,
            "ours_return": ours_ret,
            "d3rlpy_return": None,
            "ours_success": ours_succ,
            "d3rlpy_success": None,
            # end to end
            "end_to_end_epochs": e2e_epochs,
            "end_to_end_updates_per_epoch": per_epoch,
            "end_to_end_updates": e2e_updates,
            "ours_end_to_end_seconds": e2e_s,
            "ours_end_to_end_updates_per_s": e2e_updates / e2e_s,
            "ours_end_to_end_first_epoch_seconds": e2e_first,
            "ours_end_to_end_warm_seconds": e2e_warm_s,
            "ours_end_to_end_warm_updates_per_s": e2e_updates / e2e_warm_s,
            "ours_end_to_end_repeat_identical": _same_tree(bset.bcq, bset_w.bcq),
            "d3rlpy_end_to_end_seconds": None,
            "d3rlpy_end_to_end_updates_per_s": None,
            "d3rlpy_dataset_seconds": d3_dataset_s,  # building its MDPDataset, not in the above
            "ours_end_to_end_return": e2e_ret,
            "d3rlpy_end_to_end_return": None,
            "ours_end_to_end_success": e2e_succ,
            "d3rlpy_end_to_end_success": None,
            "d3rlpy_last_loss": None,
            "d3rlpy_export_agreement": None,
            **d3,
            # context
            "mode": "ours_only" if d3rlpy is None else "compared",
            "transitions": n,
            "collect_episodes": episodes,
            "data_mean_return": float(ds.meta["mean_return"]),
            "max_steps": max_steps,
            "tau": TAU,
            "target_every": TARGET_EVERY,
            "logit_reg": LOGIT_REG,
            "eval_episodes": eval_episodes,
            "d3rlpy_version": d3rlpy.__version__ if d3rlpy else None,
            "torch_version": torch.__version__ if torch else None,
            "torch_threads": torch.get_num_threads() if torch else None,
            "d3rlpy_device": device,
            "jax_backend": jax.default_backend(),
            "jax_devices": [str(d) for d in jax.devices()],
            "loadavg_1min": os.getloadavg()[0],
            "cpu_count": os.cpu_count(),
        }
        results.append(row)

        def fmt(x, spec):
            return "-" if x is None else format(x, spec)

        _say(
            progress,
            f"batch {bs}: update-only ours {ours_ups:.0f}/s, d3rlpy "
            f"{fmt(row['d3rlpy_updates_per_s'], '.0f')}/s (x{fmt(row['update_ratio'], '.1f')}); "
            f"end to end ours {e2e_s:.1f} s, d3rlpy "
            f"{fmt(row['d3rlpy_end_to_end_seconds'], '.1f')} s "
            f"(x{fmt(row['end_to_end_ratio'], '.1f')}); returns ours {ours_ret:.1f} / "
            f"{e2e_ret:.1f}, d3rlpy {fmt(row['d3rlpy_return'], '.1f')} / "
            f"{fmt(row['d3rlpy_end_to_end_return'], '.1f')}",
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
    ap.add_argument(
        "--epochs",
        type=int,
        default=None,
        help="end-to-end epochs (default: the whole number nearest to --updates)",
    )
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS, help="episode length of the env")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--torch-threads", type=int, default=TORCH_THREADS, help="torch intra-op threads"
    )
    ap.add_argument(
        "--d3rlpy-device", default="auto", help="torch device for d3rlpy (auto: cuda:0 if any)"
    )
    ap.add_argument("--ours-only", action="store_true", help="skip d3rlpy (its figures are null)")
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
            ours_only=args.ours_only,
            max_steps=args.max_steps,
            epochs=args.epochs,
            d3rlpy_device=args.d3rlpy_device,
        )

    return run_script(args, compute, human)


if __name__ == "__main__":
    raise SystemExit(main())
