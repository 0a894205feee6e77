"""The belief-value searcher in OTTO's source-tracking world (issue 36, first version): a
network V(belief) of the expected number of steps still needed to find the source, acting by
one-step lookahead through the world's exact model, trained in the model's own worlds.

After Loisy & Eloy 2022 (C0PEP0D/otto's ``learn.py``, a model-based DQN), written in JAX:

**What the network reads.** The belief over the source's cell (:mod:`tracking_infotaxis`'s
exact posterior) shifted so that the agent sits at the centre of a window of
``(2 Ngrid - 1)^ndim`` cells, zero outside the grid (:func:`egocentric`): every cell the source
may be in is inside the window wherever the agent stands, and the agent's absolute position is
not an input. The network is the project's plain MLP (:mod:`mbmarl.core.nets`, ReLU hidden
layers); its output r gives V = 1 + softplus(r): a search that has not found the source needs at
least one more step (OTTO keeps V >= 0 with non-negative last-layer weights).

**How it acts** (:func:`lookahead`). For each move, landing on y with p_end = b(y) (the source
found there) and, for every hit value h, P(h | b, y) and the posterior b'_{y,h}
(:func:`tracking_infotaxis.after_move`, the same update the heuristics use):

    Q(a) = 1 + (1 - p_end) sum_h P(h | b, a) V(b'_{a,h}),   a = argmin_a Q(a)

(a move off the grid is never taken; ties go to the first move).

**How it learns** (:func:`mbmarl.algos.belief_value_train.train`). ``lanes`` searches run side
by side (``vmap``) in the
registered world itself: each draws its first hit and its source from the model's prior (OTTO's
initialization), every later hit from the Poisson model given that source, and restarts when it
finds the source, is stuck or reaches ``episode_limit``. They act by the lookahead with
epsilon-greedy exploration (eps decays from ``eps_start`` to ``eps_end`` with e-folding time
``eps_decay`` iterations, OTTO's schedule) and every belief they hold goes to a replay buffer
(the belief on the grid and the agent's cell). Each iteration then takes ``gd_steps`` Adam steps
on minibatches of that replay towards the Bellman target min_a Q(a) computed with a target
network (loaded from the online one every ``target_every`` iterations), each input under a random
rotation or mirror of the grid when ``symmetry`` (the POMDP is symmetric under them; OTTO's
``SYM_TRAIN_RANDOMIZE``). ``protocol_lanes`` of the lanes instead run OTTO's evaluation
protocol, as OTTO's ``learn.py`` trains (no source: each hit drawn from the belief's
prediction, a miss going on until P(not found) < 1e-6); ``init_model`` starts from a trained
network. Iterations run under one compiled ``lax.scan`` per evaluation period;
between periods the searcher's mean arrival time is measured on a fixed set of worlds under
OTTO's evaluation protocol (:func:`tracking_infotaxis.bayes_episode`, hits drawn from the belief,
the arrival time its expectation).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos import registry
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.algos.belief_value_config import BeliefValueConfig
from mbmarl.algos.registry import Algorithm
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.core.rollout import Controller
from mbmarl.support.errors import InputError

# ---- what the network reads ------------------------------------------------------------------


def window_cells(env) -> int:
    """The egocentric window's size, ``(2 Ngrid - 1)^ndim``: the network's input."""
    return (2 * env.Ngrid - 1) ** env.ndim


def egocentric(m: T.Model, b, x):
    """``[2N - 1] * ndim``: the belief ``b [N] * ndim`` with the agent's cell ``x`` at the
    centre, zero outside the grid."""
    n, nd = m.env.Ngrid, m.env.ndim
    z = jnp.zeros((2 * n - 1,) * nd, b.dtype)
    return jax.lax.dynamic_update_slice(z, b, tuple(n - 1 - x[i] for i in range(nd)))


def symmetries(ndim: int) -> int:
    """The grid's rotations and mirrors: ndim! axis orders times 2^ndim flips (2, 8, 48)."""
    return math.factorial(ndim) * 2**ndim


def transform(x, k, ndim: int):
    """Symmetry ``k`` (0: none) of a window ``x [W] * ndim`` about its centre."""
    flips, order = k % 2**ndim, k // 2**ndim
    for i in range(ndim):
        x = jnp.where((flips >> i) & 1, jnp.flip(x, i), x)
    perms = list(itertools.permutations(range(ndim)))
    if len(perms) == 1:
        return x
    return jax.lax.switch(order, [lambda v, p=p: jnp.transpose(v, p) for p in perms], x)


# ---- the value network -----------------------------------------------------------------------


def init_value(key, env, hidden, input_gain: float = 1.0) -> dict:
    """The MLP ``window -> hidden... -> 1`` (:func:`mbmarl.core.nets.init_mlp`); its fixed input
    scale is ``1 / input_gain``."""
    w = window_cells(env)
    return init_mlp(key, mlp_sizes(w, hidden, 1), scale=jnp.full(w, 1.0 / input_gain))


def value(params, x):
    """V of flattened egocentric beliefs ``x [..., W]``: 1 + softplus(network)."""
    return 1.0 + jax.nn.softplus(apply_mlp(params, x)[..., 0])


def value_symmetric(params, x, ndim: int):
    """V averaged over the grid's symmetries (OTTO's ``SYM_EVAL_ENSEMBLE_AVG``)."""
    side = round(x.shape[-1] ** (1.0 / ndim))
    grid = x.reshape(x.shape[:-1] + (side,) * ndim)
    lead = x.shape[:-1]
    flat = grid.reshape((-1,) + (side,) * ndim)
    outs = [value(params, jax.vmap(lambda g, k=k: transform(g, k, ndim))(flat).reshape(
        flat.shape[0], -1)) for k in range(symmetries(ndim))]
    return jnp.mean(jnp.stack(outs), axis=0).reshape(lead)


def lookahead(m: T.Model, params, b, x, average: bool = False):
    """``[A]`` Q(a) = 1 + (1 - p_end) sum_h P(h) V(b'_{a,h}) for the agent at ``x`` with belief
    ``b``; inf for a move off the grid."""
    n, nd, nh = m.env.Ngrid, m.env.ndim, m.env.Nhits
    ys, ok = T._landing(m, x)
    ys = jnp.clip(ys, 0, n - 1)

    def one(y):
        _, p_miss, p_hit, post = T.after_move(m, b, y)
        ego = jax.vmap(lambda p: egocentric(m, p, y))(post)
        return p_miss, p_hit, ego.reshape(nh, -1)

    p_miss, p_hit, ego = jax.vmap(one)(ys)  # [A], [A, H], [A, H, W]
    flat = ego.reshape(-1, ego.shape[-1])
    v = (value_symmetric(params, flat, nd) if average else value(params, flat)).reshape(p_hit.shape)
    q = 1.0 + p_miss * (jnp.where(p_hit > T.EPS, p_hit, 0.0) * v).sum(-1)
    q = jnp.where(p_miss < T.EPS, 1.0, q)  # the source is surely there
    return jnp.where(ok, q, jnp.inf)


def choose(m: T.Model, params, b, x, average: bool = False):
    """The move of least Q (the first of equals)."""
    return jnp.argmin(lookahead(m, params, b, x, average)).astype(jnp.int32)


def bellman_target(m: T.Model, params, b, x):
    """min_a Q(a): the value the belief's lookahead gives it."""
    return lookahead(m, params, b, x).min()


# ---- acting in the world ---------------------------------------------------------------------


class ValueState(NamedTuple):
    belief: jax.Array  # [n, N, ..., N] each agent's posterior over the source's cell
    heard: jax.Array  # [n] a record of at least one hit has reached the agent
    found: jax.Array  # [n] a record of the source found has reached the agent


def value_controller(params, env, average: bool = False, p=1.0, before_hit: str = "value",
                     after_found: str = "value") -> Controller:
    """Each agent fuses its own and the arrived records (the exact belief of
    :mod:`tracking_infotaxis`; ``p``: the link's message loss), then takes the lookahead's
    move; space-aware infotaxis's instead until a record of at least one hit has reached it
    (``before_hit = "space-aware"``) and once a record of the source found has
    (``after_found = "space-aware"``): :class:`BeliefValueConfig` says why."""
    m = T.build_model(env)
    aware = (T.build_model(env, T.TrackingInfotaxisConfig(space_aware=True))
             if "space-aware" in (before_hit, after_found) else None)

    def init(key, obs):
        n = obs.shape[0]
        no = jnp.zeros(n, bool)
        return ValueState(jnp.broadcast_to(T.initial_belief(m), (n,) + (env.Ngrid,) * env.ndim),
                          no, no)

    def act(key, s: ValueState, obs):
        b, x, hit, found = T.fused_beliefs(m, key, s.belief, obs, p)
        heard, found = s.heard | hit, s.found | found
        acts = jax.vmap(lambda b, x: choose(m, params, b, x, average))(b, x)
        if aware is not None:
            use = ((~heard if before_hit == "space-aware" else False)
                   | (found if after_found == "space-aware" else False))
            acts = jnp.where(use, jax.vmap(lambda b, x: T.choose(aware, b, x))(b, x), acts)
        return acts.astype(jnp.int32), ValueState(b, heard, found)

    return Controller(init, act)


def value_episodes(env, params, key, episodes: int, batch: int = 8, average: bool = False):
    """``episodes`` of OTTO's evaluation protocol (:func:`tracking_infotaxis.bayes_episode`)
    with the lookahead deciding, in batches of ``batch`` vmapped episodes (a batch runs as
    long as its slowest); the worlds are those of ``bayes_episodes(env, cfg, key, episodes)``
    when ``batch`` divides ``episodes`` (else the first ``episodes`` of a rounded-up set)."""
    batch = max(1, min(batch, episodes))
    chunks = -(-episodes // batch)
    keys = jax.random.split(key, chunks * batch).reshape(chunks, batch, -1)
    out = _episodes_fn(env, batch, average)(keys, params)
    return jax.tree_util.tree_map(lambda v: v[:episodes], out)


_EPISODES: dict = {}


def _episodes_fn(env, batch: int, average: bool):
    """One compiled program per (world, batch, average); the parameters are its argument."""
    tag = (id(env), batch, average)
    if tag not in _EPISODES:
        m = T.build_model(env)
        p = env.default_params()

        @jax.jit
        def run(keys, params):
            def one(k):
                return T.bayes_episode(m, k, p.initial_hit, env.max_steps, 1e-6,
                                       env.stuck_limit,
                                       decide=lambda b, x: choose(m, params, b, x, average))

            out = jax.lax.map(jax.vmap(one), keys)
            return jax.tree_util.tree_map(lambda v: v.reshape(-1), out)

        _EPISODES[tag] = (env, run)  # env kept alive, so its id is not reused
    return _EPISODES[tag][1]


def protocol_summary(r, max_steps: int | None = None) -> dict:
    """OTTO's numbers of :class:`tracking_infotaxis.BayesResult`: the pooled mean (found mass
    only, as ``evaluate.py``), +- 1.96 standard errors of the episodes' means, failures; with
    ``max_steps`` also the mean with each failed episode's unfound mass found at that limit
    (a failure costs there; OTTO's mean leaves it out)."""
    r = jax.device_get(r)
    n = len(r.arrival)
    arr = np.asarray(r.arrival, float)
    pnf = np.asarray(r.p_not_found, float)
    out = {"episodes": int(n), "mean": float(np.sum(r.weighted) / (1.0 - pnf).sum()),
           "mean_of_episode_means": float(arr.mean()),
           "ci95": float(1.96 * arr.std() / math.sqrt(n)),
           "failed": int(np.sum(r.failed)), "p_not_found": float(pnf.mean()),
           "max_steps_run": int(np.max(r.steps))}
    if max_steps is not None:
        charged = arr + np.where(r.failed, pnf * np.maximum(max_steps - r.steps, 0), 0.0)
        out["mean_failures_at_limit"] = float(charged.mean())
        out["ci95_failures_at_limit"] = float(1.96 * charged.std() / math.sqrt(n))
    return out


def episode_arrays(name: str, r) -> dict:
    """Per episode of :class:`tracking_infotaxis.BayesResult` ``r``, the arrays a paired test
    reads (``name/arrival``, ``/p_not_found``, ``/failed``, ``/steps``), for an ``.npz``."""
    r = jax.device_get(r)
    return {f"{name}/{f}": np.asarray(getattr(r, f))
            for f in ("arrival", "p_not_found", "failed", "steps")}


# ---- the trained model on disk ----------------------------------------------------------------


def _meta(env) -> dict:
    return {"ndim": np.int32(env.ndim), "Ngrid": np.int32(env.Ngrid),
            "Nhits": np.int32(env.Nhits), "lambda_over_dx": np.float64(env.lambda_over_dx),
            "R_dt": np.float64(env.R_dt), "window": np.int64(window_cells(env))}


def save_model(path, params, env):
    """The value network and the world it was trained for, in one ``.npz``."""
    from mbmarl.artifacts.treeio import save_trees

    return save_trees(path, value=params, world=_meta(env))


def load_model(path, env) -> dict:
    """The value network at ``path``, refused in one line unless it was trained for ``env``'s
    physics and reads its belief window."""
    from mbmarl.artifacts.treeio import load_trees

    if not path:
        raise InputError(f"{registry.BELIEF_VALUE} needs its trained value network: --set "
                          "model=PATH (results/otto-world/belief-value/train.py writes one)")
    try:
        params, meta = load_trees(path, "value", "world")
        layers = params["layers"]
        sizes = [int(layers[0]["w"].shape[0])] + [int(layer["w"].shape[1]) for layer in layers]
        meta = {k: float(np.asarray(v)) for k, v in meta.items()}
    except (KeyError, TypeError, IndexError):
        raise InputError(f"{path}: not a {registry.BELIEF_VALUE} model (value network and "
                          "world expected)") from None
    want = {k: float(v) for k, v in _meta(env).items()}
    if sizes[0] != window_cells(env) or sizes[-1] != 1 or meta.get("window") != sizes[0]:
        raise InputError(f"{path}: the network reads {sizes[0]} cells and gives "
                          f"{sizes[-1]} value(s); this world's belief window is "
                          f"{window_cells(env)} cells (Ngrid {env.Ngrid}, {env.ndim}-D)")
    bad = [k for k in want if k != "window" and not math.isclose(meta.get(k, math.nan), want[k])]
    if bad:
        raise InputError(f"{path}: trained for another world ({', '.join(bad)}: "
                          + ", ".join(f"{meta.get(k)} not {want[k]}" for k in bad) + ")")
    return params


# ---- the registry's record ---------------------------------------------------------------------


def _label(cfg) -> str:
    """A table must not hide the heuristic where it moves the agents."""
    cfg = cfg or BeliefValueConfig()
    parts = [f"{h} infotaxis {when}" for h, when in ((cfg.before_hit, "before a hit"),
                                                   (cfg.after_found, "once found"))
             if h != "value"]
    return ", ".join([registry.BELIEF_VALUE, *parts])


def memory_bytes(env, cfg, trials: int) -> float:
    """The belief, one decision's lookahead (moves x hit values x window) and the network; the
    trials run one after another."""
    from mbmarl.settings import limits

    w = window_cells(env)
    looks = env.num_actions * env.Nhits
    sizes = mlp_sizes(w, (cfg or BeliefValueConfig()).hidden, 1)
    return (float(env.num_agents) * (env.Ngrid**env.ndim * 4 * (2 + 3 * looks)
                                     + 4.0 * looks * (2 * w + sum(sizes[1:])))
            + limits.mlp_bytes(sizes, copies=1))


ALGORITHMS = [
    Algorithm(
        name=registry.BELIEF_VALUE,
        summary="a learned value of the exact belief, acting by one-step lookahead through the "
                "model (OTTO's RL policy) in the source-tracking world; --set model=PATH",
        config=BeliefValueConfig,
        needs=frozenset({"hits", "comm"}),
        default=False,
        memory=memory_bytes,
        sequential=True,
        controller=lambda params, inputs, cfg, env: value_controller(
            load_model((cfg or BeliefValueConfig()).model, env), env, p=inputs.loss(),
            before_hit=(cfg or BeliefValueConfig()).before_hit,
            after_found=(cfg or BeliefValueConfig()).after_found),
        label=_label,
        bundle="planner",  # mbmarl.deploy.tracking_runtime flies its lookahead in numpy
    ),
]
