"""The belief-value searcher's training (:mod:`mbmarl.algos.belief_value` says what it learns
and how): ``lanes`` searches side by side in the registered world, a replay of their beliefs,
Bellman targets through the lookahead with a target network, one compiled ``lax.scan`` per
evaluation period, the mean arrival time on fixed worlds between periods."""

from __future__ import annotations

import math
import time
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.algos import registry
from mbmarl.algos import tracking_infotaxis as T
from mbmarl.algos.belief_value import (
    bellman_target,
    egocentric,
    init_value,
    lookahead,
    protocol_summary,
    symmetries,
    transform,
    value,
    value_episodes,
    window_cells,
)
from mbmarl.algos.belief_value_config import BeliefValueConfig
from mbmarl.core import buffer as replay
from mbmarl.core.nets import mlp_sizes
from mbmarl.support.errors import InputError

# ---- training --------------------------------------------------------------------------------


class Lanes(NamedTuple):
    state: object  # the world's EnvState of every lane (one agent each)
    obs: jax.Array  # [L, 1, obs_dim]
    belief: jax.Array  # [L, N, ..., N]


PROTOCOL_STREAM = 0x6F74746F  # fold_in tag of the protocol lanes' keys (apart from the rest)


class ProtocolLanes(NamedTuple):
    """Searches under OTTO's evaluation protocol (no source: hits from the belief)."""

    x: jax.Array  # [P, ndim] the agent's cell
    prev: jax.Array  # [P, ndim] its cell one step before
    repeats: jax.Array  # [P] steps in a row back where it was two steps before
    t: jax.Array  # [P] steps taken
    p_not_found: jax.Array  # [P]
    belief: jax.Array  # [P, N, ..., N]


class TrainState(NamedTuple):
    params: dict
    target: dict
    opt_state: object
    buffer: replay.Buffer  # {"belief": [C, N...], "pos": [C, ndim]}
    lanes: Lanes
    key: jax.Array
    it: jax.Array  # iterations done
    protocol: ProtocolLanes | None = None  # cfg.protocol_lanes of them (None: none)


def training_world(env, cfg: BeliefValueConfig):
    """The world the training searches run in: ``env``'s physics, one agent, restarted after
    ``episode_limit`` steps."""
    from mbmarl.envs.source_tracking import SourceTrackingEnv

    if not hasattr(env, "Ngrid"):
        raise InputError(f"{registry.BELIEF_VALUE} searches OTTO's source-tracking worlds only "
                          "(--env source-tracking, -1d, -3d)")
    return SourceTrackingEnv(1, ndim=env.ndim, lambda_over_dx=env.lambda_over_dx, R_dt=env.R_dt,
                             Ngrid=env.Ngrid, Nhits=env.Nhits, norm=env.norm,
                             max_steps=cfg.episode_limit, stuck_limit=env.stuck_limit)


def train_bytes(env, cfg: BeliefValueConfig) -> float:
    """The replay, the network (with target and Adam states) and one step's lookahead arrays
    (targets of a minibatch and the lanes' decisions)."""
    from mbmarl.settings import limits

    cells, w = env.Ngrid**env.ndim, window_cells(env)
    sizes = mlp_sizes(w, cfg.hidden, 1)
    looks = (cfg.batch_size + cfg.lanes) * env.num_actions * env.Nhits
    return (limits.buffer_bytes(cfg.buffer_size, cells + env.ndim) + limits.mlp_bytes(sizes)
            + 4.0 * looks * (3 * w + sum(sizes[1:])))


@lru_cache(maxsize=8)
def make_trainer(env, cfg: BeliefValueConfig):
    """``(init(key) -> TrainState, run(ts, iterations) -> (ts, metrics [iterations]))``,
    ``run`` compiled once per number of iterations (and kept: the same world and config
    train again without compiling)."""
    cfg.validate()
    world = training_world(env, cfg)
    m = T.build_model(world)
    wp = world.default_params()
    nd, n = world.ndim, world.Ngrid
    opt = optax.adam(cfg.lr)
    nsym = symmetries(nd)

    def fresh(key):
        obs, st = world.reset(key, wp)
        x, h = T._cells(obs, m)
        return st, obs, T.update(m, T.initial_belief(m), x[0], h[0])

    drawn = cfg.lanes - cfg.protocol_lanes  # lanes whose source is drawn

    def fresh_protocol(key):
        start = jnp.full((nd,), n // 2, jnp.int32)
        h0 = jax.random.categorical(key, jnp.log(wp.initial_hit)).astype(jnp.int32)
        zero = jnp.zeros((), jnp.int32)
        return ProtocolLanes(start, jnp.full((nd,), -1, jnp.int32), zero, zero,
                             jnp.ones((), jnp.float32),
                             T.update(m, T.initial_belief(m), start, h0))

    def init(key, start=None):
        k_net, k_lanes, key = jax.random.split(key, 3)
        params = init_value(k_net, world, cfg.hidden, cfg.input_gain) if start is None \
            else start
        st, obs, b = jax.vmap(fresh)(jax.random.split(k_lanes, drawn))
        protocol = None
        if cfg.protocol_lanes:  # a stream of their own (the drawn lanes' as without them)
            protocol = jax.vmap(fresh_protocol)(jax.random.split(
                jax.random.fold_in(k_lanes, PROTOCOL_STREAM), cfg.protocol_lanes))
        item = {"belief": jnp.zeros((n,) * nd, jnp.float32), "pos": jnp.zeros(nd, jnp.int32)}
        return TrainState(params, params, opt.init(params), replay.init(item, cfg.buffer_size),
                          Lanes(st, obs, b), key, jnp.zeros((), jnp.int32), protocol)

    def explore(params, eps, b, x, k_coin, k_rand):
        q = lookahead(m, params, b, x)
        rand = jax.random.categorical(k_rand, jnp.where(jnp.isfinite(q), 0.0, -jnp.inf))
        return jnp.where(jax.random.uniform(k_coin) < eps, rand, jnp.argmin(q)).astype(jnp.int32)

    def protocol_step(params, eps, lane: ProtocolLanes, key):
        """One step of OTTO's protocol: the hit drawn from the belief's prediction; a search
        ends when P(not found) < 1e-6, the belief holds nothing but the landing cell, at
        ``episode_limit`` or stuck, and restarts."""
        k_coin, k_rand, k_hit, k_new = jax.random.split(key, 4)
        a = explore(params, eps, lane.belief, lane.x, k_coin, k_rand)
        ys, ok = T._landing(m, lane.x)
        y = jnp.where(ok[a], ys[a], lane.x)
        _, p_miss, p_hit, post = T.after_move(m, lane.belief, y)
        h = jax.random.categorical(k_hit, jnp.log(jnp.maximum(p_hit, 0.0)))
        rep = jnp.where(jnp.all(lane.prev == y), lane.repeats + 1, 0)
        moved = ProtocolLanes(y, lane.x, rep, lane.t + 1, lane.p_not_found * p_miss, post[h])
        done = ((moved.p_not_found < 1e-6) | (p_miss <= T.EPS) | (moved.t >= cfg.episode_limit)
                | ((world.stuck_limit > 0) & (rep > world.stuck_limit)))
        new = fresh_protocol(k_new)
        return jax.tree_util.tree_map(lambda u, v: jnp.where(done, u, v), new, moved), lane.x

    def lane_step(params, eps, st, obs, b, key):
        k_coin, k_rand, k_env, k_new = jax.random.split(key, 4)
        x, _ = T._cells(obs, m)
        x = x[0]
        a = explore(params, eps, b, x, k_coin, k_rand)
        obs2, st2, _, _, info = world.step(k_env, st, a[None], wp)
        x2, h2 = T._cells(obs2, m)
        b2 = T.update(m, b, x2[0], h2[0])
        done = info["episode_done"]
        new = fresh(k_new)
        st, obs, b = jax.tree_util.tree_map(lambda u, v: jnp.where(done, u, v), new,
                                            (st2, obs2, b2))
        ended = {"done": done, "found": done & info["success"][0],
                 "length": jnp.where(done & info["success"][0], st2.steps[0], 0)}
        return (st, obs, b), x, ended

    def gd_step(carry, key, target, buf):
        params, opt_state = carry
        k_s, k_sym = jax.random.split(key)
        batch = replay.sample(buf, k_s, cfg.batch_size)
        y = jax.vmap(lambda b, x: bellman_target(m, target, b, x))(batch["belief"], batch["pos"])
        xin = jax.vmap(lambda b, x: egocentric(m, b, x))(batch["belief"], batch["pos"])
        if cfg.symmetry:
            ks = jax.random.randint(k_sym, (cfg.batch_size,), 0, nsym)
            xin = jax.vmap(lambda v, k: transform(v, k, nd))(xin, ks)
        xin = xin.reshape(cfg.batch_size, -1)

        def loss_fn(p):
            v = value(p, xin)
            return 0.5 * jnp.mean((v - y) ** 2), v

        (loss, v), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state), {"loss": loss, "value": v.mean(), "target": y.mean()}

    def iteration(ts: TrainState, _):
        key, k_lanes, k_gd = jax.random.split(ts.key, 3)
        eps = jnp.maximum(cfg.eps_start * jnp.exp(-ts.it / cfg.eps_decay), cfg.eps_end)
        ln = ts.lanes
        held = ln.belief
        (st, obs, b), seen, ended = jax.vmap(
            lambda s, o, bb, k: lane_step(ts.params, eps, s, o, bb, k))(
            ln.state, ln.obs, ln.belief, jax.random.split(k_lanes, drawn))
        protocol = ts.protocol
        if protocol is not None:  # their beliefs join the replay after the drawn lanes'
            held = jnp.concatenate([held, protocol.belief])
            k_protocol = jax.random.fold_in(ts.key, PROTOCOL_STREAM)
            protocol, at = jax.vmap(lambda ln, k: protocol_step(ts.params, eps, ln, k))(
                protocol, jax.random.split(k_protocol, cfg.protocol_lanes))
            seen = jnp.concatenate([seen, at])
        buf = replay.add(ts.buffer, {"belief": held, "pos": seen})
        sync = ts.it % cfg.target_every == 0
        target = jax.tree_util.tree_map(lambda p, t: jnp.where(sync, p, t), ts.params, ts.target)

        def learn(carry):
            carry, out = jax.lax.scan(lambda c, k: gd_step(c, k, target, buf), carry,
                                      jax.random.split(k_gd, cfg.gd_steps))
            return carry, jax.tree_util.tree_map(jnp.mean, out)

        def wait(carry):
            nan = jnp.full((), jnp.nan, jnp.float32)
            return carry, {"loss": nan, "value": nan, "target": nan}

        ready = (buf.size >= max(cfg.learning_starts, cfg.batch_size)) & (cfg.gd_steps > 0)
        (params, opt_state), out = jax.lax.cond(ready, learn, wait, (ts.params, ts.opt_state))
        found = ended["found"].sum()
        metrics = {**out, "eps": eps, "episodes": ended["done"].sum(), "found": found,
                   "found_length": ended["length"].sum() / jnp.maximum(found, 1),
                   "buffer": buf.size}
        ts = TrainState(params, target, opt_state, buf, Lanes(st, obs, b), key, ts.it + 1,
                        protocol)
        return ts, metrics

    init = jax.jit(init)  # one program (eagerly, the vmapped resets dispatch op by op)
    runs: dict = {}

    def run(ts: TrainState, iterations: int):
        if iterations not in runs:
            runs[iterations] = jax.jit(
                lambda t: jax.lax.scan(iteration, t, None, length=iterations))
        return runs[iterations](ts)

    return init, run


def train(env, cfg: BeliefValueConfig, seed: int = 0, log=print, tune_key=None,
          on_eval=None, budget_s: float | None = None):
    """Train for ``cfg.iterations`` (or until ``budget_s`` seconds have passed, checked after
    every evaluation); every ``cfg.eval_every`` iterations the mean arrival time on
    ``cfg.eval_episodes`` fixed worlds (``tune_key``; default: a stream of its own, never the
    evaluation phase's) under OTTO's protocol. Returns ``(final params, best params,
    history)``: the best by that mean with failures charged at the step limit;
    ``on_eval(history, params, best)`` after every evaluation (to write the curves as they
    come)."""
    from mbmarl.core.loop import phase_key
    from mbmarl.settings.limits import check_memory

    check_memory(train_bytes(env, cfg), f"{registry.BELIEF_VALUE} training (buffer_size, "
                                        "hidden, batch_size, lanes)")
    init, run = make_trainer(env, cfg)
    key = phase_key(seed, "online", registry.BELIEF_VALUE)
    tune_key = jax.random.fold_in(key, 1) if tune_key is None else tune_key
    if cfg.init_model:
        from mbmarl.algos.belief_value import load_model

        start = load_model(cfg.init_model, env)
        sizes = [int(ly["w"].shape[1]) for ly in start["layers"][:-1]]
        if tuple(sizes) != tuple(cfg.hidden):
            raise InputError(f"{cfg.init_model}: hidden layers {sizes}, the config says "
                              f"{list(cfg.hidden)}")
        ts = init(key, jax.tree_util.tree_map(jnp.asarray, start))
    else:
        ts = init(key)
    history = {"iterations": [], "loss": [], "value": [], "target": [], "eps": [],
               "found_per_iteration": [], "found_length": [], "eval": []}
    best, best_mean = ts.params, math.inf
    t0, done = time.perf_counter(), 0

    def evaluate(params, at):
        te = time.perf_counter()
        r = value_episodes(env, params, tune_key, cfg.eval_episodes)
        s = {"iteration": at, **protocol_summary(r, env.max_steps),
             "seconds": round(time.perf_counter() - te, 1),
             "elapsed": round(time.perf_counter() - t0, 1)}
        history["eval"].append(s)
        return s

    s = evaluate(ts.params, 0)
    log(f"iteration 0: mean arrival {s['mean']:.2f} +- {s['ci95']:.2f} ({s['failed']} failed)")
    while done < cfg.iterations:
        k = min(cfg.eval_every, cfg.iterations - done)
        tc = time.perf_counter()
        ts, metrics = run(ts, k)
        metrics = jax.device_get(metrics)
        train_s = time.perf_counter() - tc
        done += k
        history["iterations"].extend(range(done - k + 1, done + 1))
        for name in ("loss", "value", "target", "eps", "found_length"):
            history[name].extend(float(v) for v in metrics[name])
        history["found_per_iteration"].extend(int(v) for v in metrics["found"])
        s = evaluate(ts.params, done)
        s["train_seconds"] = round(train_s, 1)
        if s["mean_failures_at_limit"] < best_mean:
            best, best_mean = ts.params, s["mean_failures_at_limit"]
            s["best"] = True
        loss = np.nanmean(metrics["loss"]) if np.isfinite(metrics["loss"]).any() else math.nan
        log(f"iteration {done}: loss {loss:.3f}, eps {float(metrics['eps'][-1]):.3f}, mean "
            f"arrival {s['mean']:.2f} +- {s['ci95']:.2f} ({s['failed']} failed; train "
            f"{train_s:.0f} s, eval {s['seconds']:.0f} s, {time.perf_counter() - t0:.0f} s in all)")
        if on_eval is not None:
            on_eval(history, ts.params, best)
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            log(f"stopped after {done} iterations: the budget of {budget_s:.0f} s is spent")
            break
    if not all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree_util.tree_leaves(ts.params)):
        raise InputError(f"{registry.BELIEF_VALUE}: training diverged (NaN or inf parameters)")
    return ts.params, best, history
