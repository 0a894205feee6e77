"""Phase 2, discrete BCQ (Sect. II-B, eqs. 1-2; Fujimoto et al. 2019, discrete version).

Networks: Q_bcq and its target T_bcq, and the generative model G, a classifier of the data's
actions, so softmax(G(s)) ~ pi_b(a|s). Defaults as the paper: one hidden layer of 256 each.

Action filter C: G(a|s) / max_a' G(a'|s) >= tau (tau = 0.3). tau = 0 admits every action
(Q-learning); tau = 1 admits only argmax G (cloning of the data's behavior).
Policy (eq. 1): argmax of Q_bcq over the admitted actions.

Target (eq. 2): r + gamma * T_bcq(s', a') over the admitted a'. How a' is chosen:
- ``target="paper"`` (default): the paper's eq. 2, a' = argmax over admitted a' of T_bcq(s', a');
- ``target="double"``: the reference implementation (and d3rlpy), a' = argmax over admitted a'
  of Q_bcq(s', a'), evaluated by T_bcq.
The filter on s' always uses the current G. Loss: Huber of the TD error (the reference
implementation's; ``huber=False`` gives the paper's DQN loss 1/2 TD error^2) + cross-entropy of
G on the data's actions + ``logit_reg`` x mean squared logits of G (the reference
implementation's 1e-2 regularizer). The target network is loaded from Q every 1000 updates (the
paper gives no value for BCQ). Both defaults were chosen on measurements: with the squared loss
and a sync every 100 updates, Q-values grew to several hundred and greedy policies pushed into
the walls (mean return -10 to -50, <= 10 % success on a 100-episode DQN data set); with Huber and
1000, the same data gave +10 to +70 and up to 45 % success (see docs/pipeline.md).
Training is compiled per epoch (one ``lax.scan`` over the shuffled batches of the whole data set:
"for each epoch, we train the whole data set D once").
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import optax

from mbmarl.algos import registry
from mbmarl.algos.bcq_config import BCQConfig
from mbmarl.algos.registry import Algorithm
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.core.qlearn import QState, Transition, init_qstate, q_update
from mbmarl.core.rollout import Controller
from mbmarl.support.errors import InputError

NEG = -1e9





def init_bcq(key, obs_dim, num_actions, cfg: BCQConfig, obs_scale=None) -> dict:
    kq, kg = jax.random.split(key)
    sizes = mlp_sizes(obs_dim, cfg.hidden, num_actions)
    return {"q": init_mlp(kq, sizes, obs_scale), "g": init_mlp(kg, sizes, obs_scale)}


def admitted(g_params, obs, tau):
    """Condition C: G(a|s) / max G(.|s) >= tau, as a boolean mask [..., A]. ``tau`` may be a
    traced value; tau <= 0 admits every action whatever G says (exactly Q-learning)."""
    logp = jax.nn.log_softmax(apply_mlp(g_params, obs), axis=-1)
    ok = logp - logp.max(-1, keepdims=True) >= jnp.log(jnp.maximum(tau, 1e-30))
    return ok | (jnp.asarray(tau) <= 0)


def bcq_act(q_params, g_params, obs, tau):
    """Eq. 1: the admitted action with the largest Q_bcq."""
    q = apply_mlp(q_params, obs)
    return jnp.argmax(jnp.where(admitted(g_params, obs, tau), q, NEG), axis=-1).astype(jnp.int32)


def greedy_controller(q_params, g_params, tau) -> Controller:
    """One BCQ network acting greedily by eq. 1 on every agent's own observation."""
    return Controller(lambda k, o: (), lambda k, s, o: (bcq_act(q_params, g_params, o, tau), s))


def _q_of(p, obs):
    return apply_mlp(p["q"], obs)


def bcq_next_value(tau: float, target: str):
    def next_value(params, target_params, batch: Transition):
        ok = admitted(params["g"], batch.next_obs, tau)
        t = apply_mlp(target_params["q"], batch.next_obs)
        if target == "paper":
            return jnp.where(ok, t, NEG).max(-1)
        a = jnp.argmax(jnp.where(ok, apply_mlp(params["q"], batch.next_obs), NEG), axis=-1)
        return jnp.take_along_axis(t, a[:, None], axis=-1)[:, 0]

    return next_value


def imitation_loss(logit_reg):
    def loss(params, batch: Transition):
        logits = apply_mlp(params["g"], batch.obs)
        nll = -jnp.take_along_axis(jax.nn.log_softmax(logits), batch.action[:, None], -1).mean()
        return nll + logit_reg * (logits**2).mean(), {"imitation_nll": nll}

    return loss


@lru_cache(maxsize=16)
def make_bcq_trainer(cfg: BCQConfig, epoch_batches: int | None = None):
    """Return (init(params) -> QState, train_epoch(qs, data, key) -> (qs, metrics)).

    ``data`` is a :class:`Transition` of device arrays holding the whole data set. An epoch is
    one pass over the shuffled data set (the paper), or with ``epoch_batches`` that many
    batches drawn from consecutive shuffles of it (ours: the same number of updates whatever
    the data set's size, to tell the data's effect from the updates')."""
    cfg.validate()
    optimizer = optax.adam(cfg.lr)
    update = partial(
        q_update,
        optimizer=optimizer,
        gamma=cfg.gamma,
        target_every=cfg.target_every,
        next_value=bcq_next_value(cfg.tau, cfg.target),
        huber=cfg.huber,
        extra_loss=imitation_loss(cfg.logit_reg),
        q_fn=_q_of,
    )

    def init(params):
        return init_qstate(params, optimizer)

    @jax.jit
    def train_epoch(qs: QState, data: Transition, key):
        n = data.action.shape[0]
        nb = n // cfg.batch_size
        if nb < 1:
            raise InputError(f"data set of {n} transitions is smaller than one batch")
        if epoch_batches is None:
            perm = jax.random.permutation(key, n)[: nb * cfg.batch_size]
        else:
            nb = epoch_batches
            passes = -(-nb * cfg.batch_size // n)
            keys = jax.random.split(key, passes)
            perm = jax.vmap(lambda k: jax.random.permutation(k, n))(keys).reshape(-1)
            perm = perm[: nb * cfg.batch_size]
        perm = perm.reshape(nb, cfg.batch_size)

        def body(qs, idx):
            batch = jax.tree_util.tree_map(lambda x: x[idx], data)
            return update(qs, batch)

        qs, metrics = jax.lax.scan(body, qs, perm)
        return qs, jax.tree_util.tree_map(jnp.mean, metrics)

    return init, train_epoch


def dataset_transitions(ds) -> Transition:
    return Transition(
        obs=jnp.asarray(ds["obs"]),
        action=jnp.asarray(ds["actions"]),
        reward=jnp.asarray(ds["rewards"]),
        next_obs=jnp.asarray(ds["next_obs"]),
        terminal=jnp.asarray(ds["terminals"]),
    )


ALGORITHMS = [
    Algorithm(
        name=registry.BCQ,
        bundle="actor",  # one policy for every agent: mbmarl.deploy.actor_runtime
        summary="the single plain BCQ policy: no R&ESN, no filter, no selector (the ablation)",
        needs=frozenset({"behaviors"}),
        controller=lambda params, inputs, cfg, env: greedy_controller(
            inputs.behaviors["bcq"], inputs.behaviors["g"], inputs.behaviors["tau"]
        ),
    )
]
