"""The behavior filter (Fig. 2): drop low-reward pool models, keep the n most mutually different.

1. Reward: every pool model is deployed greedily (eq. 1) on all agents for the same
   ``episodes`` episodes (same keys for every model); its reward is the mean per-agent return.
2. Low-reward removal (the paper gives no rule): models whose reward is below the pool median
   are dropped, but at least ``n`` of the best always stay.
3. Diversity: a common set of test states is sampled from the environment (observations at
   reset, i.e. the environment's start distribution over the whole field). A Q-network becomes
   a distribution per state as softmax(Q(s, .) / temperature) over the BCQ-admitted actions,
   mixed with ``smoothing`` of the uniform distribution so every KL is finite.
   KL_ij = mean over states of sum_a O_j (log O_j - log O_i) (the paper's formula, KL(O_j||O_i)),
   KLV_i = sum over j != i of KL_ij; the n models with the largest KLV are the behaviors.

That is ``filter = "paper"``. Ours, for the ablations (:func:`choose`):
- ``"top"``: the n best by score, no diversity;
- ``"diverse-good"``: keep the models within ``margin`` of the best score (at least the n
  best), then the n largest KLV among those: diverse, but only among the good.
The score is the paper's reward (``score = "reward"``) or ``"success"``: the fraction of
agent-episodes that found the source, ties broken by fewer steps (reward can be gamed by loops
that gain more than they lose).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos.bcq import admitted, greedy_controller
from mbmarl.core.nets import apply_mlp
from mbmarl.core.rollout import rollout


def evaluate_pool(env, params, q_stack, g_params, tau, key, episodes: int):
    """Per-agent returns ``[P, episodes, n]`` and successes of every stacked Q-network."""
    res = _run_pool(env, float(tau), int(episodes), params, q_stack, g_params, key)
    return np.asarray(res.returns), np.asarray(res.success), np.asarray(res.steps)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _run_pool(env, tau, episodes, params, q_stack, g_params, key):
    """Compiled once per (environment, tau, episodes, shapes): seeds reuse it."""
    keys = jax.random.split(key, episodes)

    def one_model(q):
        ctl = greedy_controller(q, g_params, tau)
        return jax.vmap(lambda k: rollout(env, params, ctl, k, int(env.max_steps)))(keys)

    return jax.lax.map(one_model, q_stack)


def sample_test_states(env, params, key, count: int) -> jax.Array:
    n_resets = -(-count // env.num_agents)
    obs, _ = jax.vmap(lambda k: env.reset(k, params))(jax.random.split(key, n_resets))
    return obs.reshape(-1, env.obs_dim)[:count]


def action_distributions(q_stack, g_params, states, tau, temperature=1.0, smoothing=1e-3):
    """``[P, S, A]`` per-state action distributions of every stacked Q-network."""
    ok = admitted(g_params, states, tau)

    def one(q):
        logits = jnp.where(ok, apply_mlp(q, states) / temperature, -jnp.inf)
        p = jax.nn.softmax(logits, axis=-1)
        return (1 - smoothing) * p + smoothing / p.shape[-1]

    return jax.vmap(one)(q_stack)


def kl_matrix(dists) -> np.ndarray:
    """KL[i, j] = mean_s sum_a O_j (log O_j - log O_i)."""
    logd = jnp.log(dists)
    kl = jnp.einsum("jsa,jsa->j", dists, logd)[None, :] - jnp.einsum("jsa,isa->ij", dists, logd)
    kl = np.maximum(np.asarray(kl / dists.shape[1]), 0.0)  # >= 0; rounding made tiny negatives
    np.fill_diagonal(kl, 0.0)
    return kl


def reward_filter(rewards: np.ndarray, n: int) -> np.ndarray:
    """Indices kept: at or above the median reward, at least the ``n`` best."""
    order = np.argsort(-rewards, kind="stable")
    keep = set(np.flatnonzero(rewards >= np.median(rewards)).tolist()) | set(order[:n].tolist())
    return np.array(sorted(keep))


def select_diverse(kl: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(indices of the n largest KLV, KLV of every model)."""
    klv = kl.sum(axis=1) - np.diag(kl)
    return np.sort(np.argsort(-klv, kind="stable")[:n]), klv


FILTERS = ("paper", "top", "diverse-good")
SCORES = ("reward", "success")


def pool_scores(returns, success, steps, max_steps: int, score: str) -> np.ndarray:
    """One number per pool model from :func:`evaluate_pool`'s ``[P, episodes, n]`` arrays."""
    if score == "reward":
        return returns.mean(axis=(1, 2))
    found = success.mean(axis=(1, 2))
    # ties broken by speed, by less than one agent-episode's worth of success
    mean_steps = np.where(success, steps, max_steps).mean(axis=(1, 2))
    return found - 1e-6 * mean_steps / max(max_steps, 1)


def choose(scores: np.ndarray, kl_of, n: int, filter: str = "paper", margin: float = 0.1):
    """``(chosen pool indices, kept after the score step, KLV of the kept)``; ``kl_of(kept)``
    is the KL matrix of the kept models."""
    order = np.argsort(-scores, kind="stable")
    if filter == "top":
        kept = np.sort(order[:n])
        return kept, kept, np.zeros(len(kept))
    if filter == "paper":
        kept = reward_filter(scores, n)
    else:
        good = np.flatnonzero(scores >= scores.max() - margin)
        kept = np.array(sorted(set(good.tolist()) | set(order[:n].tolist())))
    local, klv = select_diverse(kl_of(kept), n)
    return kept[local], kept, klv
