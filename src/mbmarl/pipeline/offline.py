"""Phase 2 end to end (Algorithm 1): BCQ epochs, R&ESN every e epochs into a pool, the filter.

By default training stops as soon as the pool holds ``pool_size`` models (Algorithm 1's
break); with the defaults (e = 2, k = 4, pool 12) that is after 6 epochs over the data set.
``epochs`` may ask for more: BCQ then keeps training after the pool is full, which only changes
the plain BCQ policy. The paper gives no values for e, k or the pool size. The noise-free Q_bcq
at the end is the plain BCQ policy of the ablation.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos import behavior_filter as bf
from mbmarl.algos.bcq import dataset_transitions, init_bcq, make_bcq_trainer
from mbmarl.algos.resn import action_agreement, calibrated_scale, replicate_with_noise
from mbmarl.core import loop
from mbmarl.pipeline.behaviors import BehaviorSet
from mbmarl.pipeline.offline_config import OfflineConfig
from mbmarl.support.errors import InputError


def train_offline(
    ds, env, cfg: OfflineConfig | None = None, progress=None, provenance=None, seed: int = 0
):
    """Return a :class:`BehaviorSet`, drawing from the seed's offline stream
    (``phase_key(seed, "offline")``). ``progress(stage, done, total, info)`` between steps."""
    cfg = cfg or OfflineConfig()
    cfg.validate()
    if ds.obs_dim != env.obs_dim or ds.num_actions != env.num_actions:
        raise InputError(
            f"dataset (obs {ds.obs_dim}, actions {ds.num_actions}) does not match "
            f"the environment (obs {env.obs_dim}, actions {env.num_actions})"
        )
    params = env.default_params()
    key = loop.phase_key(seed, "offline")
    k_init, k_train, k_noise, k_eval, k_states, k_bcq = jax.random.split(key, 6)
    init, train_epoch = make_bcq_trainer(cfg.bcq, cfg.epoch_batches)
    qs = init(init_bcq(k_init, ds.obs_dim, ds.num_actions, cfg.bcq, ds.obs_scale))
    data = dataset_transitions(ds)
    states = bf.sample_test_states(env, params, k_states, cfg.test_states)
    pool, history, noise_scales, agreement = [], [], [], []
    epochs = cfg.total_epochs
    epoch_keys = jax.random.split(k_train, epochs)
    noise_keys = jax.random.split(k_noise, epochs)
    for epoch in range(1, epochs + 1):
        qs, metrics = train_epoch(qs, data, epoch_keys[epoch - 1])
        metrics = {k: float(v) for k, v in metrics.items()}
        history.append({"epoch": epoch, **metrics})  # no wall-clock: same seed, same bytes
        if epoch % cfg.resn_every == 0 and sum(_count(p) for p in pool) < cfg.pool_size:
            scale = cfg.noise_scale
            if cfg.noise_agreement is not None:
                scale = calibrated_scale(noise_keys[epoch - 1], qs.params["q"], cfg.replicas,
                                         qs.params["g"], states, cfg.bcq.tau,
                                         cfg.noise_agreement)
            copies = replicate_with_noise(noise_keys[epoch - 1], qs.params["q"], cfg.replicas,
                                          scale)
            noise_scales.append(float(scale))
            agreement.append(float(action_agreement(copies, qs.params["q"], qs.params["g"],
                                                    states, cfg.bcq.tau)))
            pool.append(copies)
        if progress:
            progress("train", epoch, epochs, history[-1])
    pool_q = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[: cfg.pool_size], *pool)
    if not all_finite(qs.params) or not all_finite(pool_q):
        raise InputError(
            "offline training diverged: the networks hold NaN or inf (try a smaller lr or "
            "noise scale)"
        )
    g = qs.params["g"]
    tau = cfg.bcq.tau

    returns, success, steps = bf.evaluate_pool(
        env, params, pool_q, g, tau, k_eval, cfg.eval_episodes
    )
    rewards = returns.mean(axis=(1, 2))
    scores = bf.pool_scores(returns, success, steps, int(env.max_steps), cfg.score)
    if progress:
        progress("filter", 1, 2, {"pool_rewards": rewards.tolist()})
    kl = bf.kl_matrix(bf.action_distributions(pool_q, g, states, tau, cfg.temperature))
    chosen, kept, klv = bf.choose(
        scores, lambda k: kl[np.ix_(k, k)], cfg.behaviors, cfg.filter, cfg.filter_margin
    )
    if progress:
        progress("filter", 2, 2, {"chosen": chosen.tolist()})
    bcq_returns, bcq_success, _ = bf.evaluate_pool(
        env,
        params,
        jax.tree_util.tree_map(lambda x: x[None], qs.params["q"]),
        g,
        tau,
        k_bcq,
        cfg.bcq_eval_episodes,
    )
    collection = ds.arrays.get("episode_returns")
    info = {
        "tau": tau,
        "behaviors": int(len(chosen)),
        "pool": int(cfg.pool_size),
        "chosen": chosen.tolist(),
        "rewards": rewards[chosen].tolist(),
        "scores": scores[chosen].tolist(),
        "klv": klv[np.searchsorted(kept, chosen)].tolist(),
        "kl_matrix": kl[np.ix_(chosen, chosen)].tolist(),
        "mean_pairwise_kl": _mean_offdiag(kl[np.ix_(chosen, chosen)]),
        "bcq_return": float(bcq_returns.mean()),
        "bcq_success_rate": float(bcq_success.mean()),
        "collection_return": float(collection.mean()) if collection is not None else None,
        "pool_rewards": rewards.tolist(),
        "pool_success_rate": success.mean(axis=(1, 2)).tolist(),
        "pool_scores": scores.tolist(),
        "noise_scales": noise_scales,  # one per R&ESN
        "noise_agreement": agreement,  # per R&ESN: copies acting as the BCQ they copy
        "reward_filter_kept": kept.tolist(),  # what the score step kept (all filters)
        "pool_kl_matrix": kl.tolist(),  # every pool model's
        "pool_klv": klv.tolist(),  # KLV of the kept, in the order of reward_filter_kept
        "training": history,
        "config": asdict(cfg),
        "seed": int(seed),
        "env": env.describe(),
        "env_spec": env.spec.to_dict() if getattr(env, "spec", None) else None,
        "obs_scale": np.asarray(ds.obs_scale).tolist(),
        "provenance": provenance or {},
    }
    q = jax.tree_util.tree_map(lambda x: x[chosen], pool_q)
    return BehaviorSet(q=q, g=g, bcq=qs.params["q"], info=info)


def all_finite(tree) -> bool:
    return all(bool(np.isfinite(np.asarray(x)).all()) for x in jax.tree_util.tree_leaves(tree))


def _mean_offdiag(m: np.ndarray) -> float:
    n = len(m)
    return float((m.sum() - np.trace(m)) / (n * (n - 1))) if n > 1 else 0.0


def _count(stacked) -> int:
    return int(jax.tree_util.tree_leaves(stacked)[0].shape[0])


def dataset_provenance(path, ds, env, shown=None) -> dict:
    """Where a behavior set's data came from: the data set folder (as ``shown``, a run folder's
    relative name, or the path), the hash of its transitions, the environment and the collector."""
    from pathlib import Path

    return {
        "dataset": str(path) if shown is None else shown,
        "dataset_hash": file_hash(Path(path) / "transitions.npz"),
        "env_spec": env.spec.to_dict(),
        "collector": ds.meta.get("collector"),
    }


def file_hash(path, chunk=1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()[:16]
