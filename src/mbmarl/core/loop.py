"""The loop kit every learner and controller runs on: one random stream per phase, one episode
scan, one chunked driver for 1..K seeds, and the small pieces they all need.

Random streams: ``phase_key(seed, phase, name)`` is ``fold_in(PRNGKey(seed), phase id)``,
folded once more with the algorithm's name where several algorithms share a phase. Collection,
offline training, every learner's online training and evaluation therefore never draw from the
same key, so online episode i does not start where collection episode i started.

An episode (:func:`run_episode`) is reset, then a ``lax.scan`` over ``num_steps`` steps in
blocks of ``block`` steps. A learner supplies :class:`Hooks`: what to do at the start of an
episode, how to act, what to learn from each step, what to do after each block and at the end.
"""

from __future__ import annotations

import weakref
import zlib
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.core.metrics import episode_metrics
from mbmarl.support.errors import InputError

PHASES = {"collect": 1, "offline": 2, "online": 3, "evaluate": 4}

# The name of the seed axis that ``run_chunk`` is vmapped over (``jax.vmap(run_chunk,
# axis_name=SEED_AXIS)``, as :func:`drive` does): an episode that stops early then stops when
# every seed is done, one decision for all seeds. Without it, ``vmap`` turns each seed's own
# stop into a select of the whole carry (replay buffers included) after every segment, which
# costs more than the steps it saves.
SEED_AXIS = "seeds"


def phase_key(seed: int, phase: str, name: str | None = None):
    """The key of one (seed, phase[, algorithm]) stream."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**31:
        raise InputError(f"seed must be an integer in 0..2**31-1, got {seed!r}")
    key = jax.random.fold_in(jax.random.PRNGKey(int(seed)), PHASES[phase])
    if name is not None:
        key = jax.random.fold_in(key, zlib.crc32(name.encode()) & 0x7FFFFFFF)
    return key


def run_keys(key, episodes: int):
    """``(init key, [episodes] episode keys)`` of one stream."""
    k_init, k_run = jax.random.split(key)
    return k_init, jax.random.split(k_run, episodes)


def episode_keys(episode_key):
    """``(reset, begin, steps, end)``: the four sub-keys of one episode's key."""
    return jax.random.split(episode_key, 4)


def step_keys(step_key):
    """``(act, env, learn)``: the three sub-keys of one step's key."""
    return jax.random.split(step_key, 3)


def reset_key(episode_key):
    """The key an episode resets with."""
    return episode_keys(episode_key)[0]


def per_step_keys(episode_key, num_steps: int):
    """``[num_steps, 3]`` keys: every step's ``(act, env, learn)`` in :func:`run_episode` (the
    loop without ``after_block``), for a caller that steps the episode itself (the robot
    runtime's simulator) and must see what the compiled episode sees."""
    k_steps = episode_keys(episode_key)[2]
    return jax.vmap(step_keys)(jax.random.split(k_steps, num_steps))


def masked(mask, new, old):
    """``where(mask, new, old)`` leaf by leaf; ``mask`` broadcasts over the leading axes."""
    mask = jnp.asarray(mask)

    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y)

    return jax.tree_util.tree_map(pick, new, old)


def epsilon_greedy(key, q_values, eps):
    """One action per row of ``q_values [n, A]``: uniform with probability ``eps``, else argmax."""
    k1, k2 = jax.random.split(key)
    n, a = q_values.shape
    explore = jax.random.uniform(k1, (n,)) < eps
    rand = jax.random.randint(k2, (n,), 0, a)
    return jnp.where(explore, rand, jnp.argmax(q_values, -1)).astype(jnp.int32)


def make_optimizer(lr: float, max_grad_norm: float = 0.0) -> optax.GradientTransformation:
    """Adam, with gradients clipped to a global norm first when ``max_grad_norm > 0``."""
    adam = optax.adam(lr)
    if max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)
    return adam


class Step(NamedTuple):
    """What one environment step hands to a learner."""

    obs: jax.Array  # [n, D] before the step
    actions: jax.Array  # [n]
    rewards: jax.Array  # [n]
    next_obs: jax.Array  # [n, D]
    info: dict
    active: jax.Array  # [n] bool, not done before the step


def _no_learn(key, carry, ep, step):
    return carry, ep, None


class Hooks(NamedTuple):
    """The parts of an episode that differ between learners (all pure, all traceable).

    - ``begin(key, carry, obs) -> ep``: per-episode state after the reset;
    - ``act(key, carry, ep, obs) -> (actions [n], ep)``;
    - ``learn(key, carry, ep, step) -> (carry, ep, out)``: after every step; ``out`` is stacked
      over the steps and handed to ``end``;
    - ``after_block(key, carry, ep) -> carry``: after every ``block`` steps (updates that run
      every k steps, without a conditional that ``vmap`` would turn into every step);
    - ``end(key, carry, ep, outs, state) -> (carry, metrics)``: extra per-episode metrics.
    """

    begin: Callable
    act: Callable
    learn: Callable = _no_learn
    after_block: Callable | None = None
    end: Callable | None = None


def run_episode(env, params, hooks: Hooks, carry, key, num_steps: int, block: int = 1,
                stop_early: int = 0):
    """One episode; returns ``(carry, metrics, outs, state, returns [n])``.

    ``outs`` has a leading step axis (``blocks * block`` long; steps past ``num_steps`` find
    every agent done and change nothing).

    ``stop_early = k > 0`` runs the steps in segments of ``k`` (a multiple of ``block`` that
    divides the episode) and stops after the segment in which every agent is done: there are
    no steps after the end. The keys are the full-length episode's, so the result is the same
    as without it for hooks that change nothing once every agent is done. The ``outs`` of the
    segments never run are zeros (so a ``Step.active`` stacked there reads False): hooks that
    stack per-step outs must ignore what is not active, as REINFORCE's masked loss does."""
    k_reset, k_begin, k_steps, k_end = episode_keys(key)
    obs, state = env.reset(k_reset, params)
    ep = hooks.begin(k_begin, carry, obs)

    def one_step(c, k):
        carry, ep, obs, state, total = c
        k_act, k_env, k_learn = step_keys(k)
        actions, ep = hooks.act(k_act, carry, ep, obs)
        active = ~state.done
        next_obs, state, rewards, _, info = env.step(k_env, state, actions, params)
        carry, ep, out = hooks.learn(
            k_learn, carry, ep, Step(obs, actions, rewards, next_obs, info, active)
        )
        return (carry, ep, next_obs, state, total + rewards), out

    c0 = (carry, ep, obs, state, jnp.zeros(env.num_agents, jnp.float32))
    if hooks.after_block is None:
        step_fn, keys = one_step, jax.random.split(k_steps, num_steps)
    else:
        blocks = -(-num_steps // block)

        def step_fn(c, ks):
            c, outs = jax.lax.scan(one_step, c, ks[1:])
            carry, ep, *rest = c
            return (hooks.after_block(ks[0], carry, ep), ep, *rest), outs

        keys = jax.random.split(k_steps, blocks * (block + 1)).reshape(blocks, block + 1, -1)
    if stop_early:
        per_segment = stop_early // (block if hooks.after_block else 1)
        c, outs = _until_done(step_fn, c0, keys, per_segment)
    else:
        c, outs = jax.lax.scan(step_fn, c0, keys)
    if hooks.after_block is not None and outs is not None:
        outs = jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), outs)
    carry, ep, _, state, total = c
    metrics = episode_metrics(total, state)
    if hooks.end is not None:
        carry, more = hooks.end(k_end, carry, ep, outs, state)
        metrics = {**metrics, **more}
    return carry, metrics, outs, state, total


def segment(num_steps: int, block: int = 1, target: int = 50) -> int:
    """The largest multiple of ``block`` that divides ``num_steps`` and is at most ``target``
    (at least ``block``): how often :func:`run_episode` checks whether every agent is done. A
    check costs a select of the whole carry under ``vmap``, so not every step."""
    blocks = -(-num_steps // block)
    best = 1
    for k in range(1, blocks + 1):
        if blocks % k == 0 and k * block <= max(target, block):
            best = k
    return best * block


def _until_done(step_fn, c0, keys, per_segment: int):
    """``lax.scan(step_fn, c0, keys)`` in segments of ``per_segment`` keys, stopping once
    every agent is done (``state.done``, the carry's 4th entry); the ``outs`` of segments not
    run stay zero."""
    total = keys.shape[0]
    if per_segment < 1 or total % per_segment:
        raise ValueError(f"stop_early segments of {per_segment} do not divide {total} steps")
    segs = keys.reshape(total // per_segment, per_segment, *keys.shape[1:])
    _, shapes = jax.eval_shape(lambda c, k: jax.lax.scan(step_fn, c, k), c0, segs[0])
    outs0 = jax.tree_util.tree_map(lambda x: jnp.zeros((segs.shape[0], *x.shape), x.dtype),
                                   shapes)

    def cond(x):
        i, c, _ = x
        return (i < segs.shape[0]) & ~_every_seed_done(c[3].done.all())

    def body(x):
        i, c, outs = x
        c, o = jax.lax.scan(step_fn, c, segs[i])
        return i + 1, c, jax.tree_util.tree_map(lambda b, v: b.at[i].set(v), outs, o)

    _, c, outs = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), c0, outs0))
    return c, jax.tree_util.tree_map(lambda b: b.reshape(total, *b.shape[2:]), outs)


def _every_seed_done(done):
    """``done`` for this seed, or for every seed where the caller is vmapped over
    :data:`SEED_AXIS` (then unbatched: the loop needs no per-seed select). Seeds that finish
    first run on, which changes nothing: the hooks that stop early do nothing once done."""
    try:
        return jax.lax.pmin(done.astype(jnp.int32), SEED_AXIS) > 0
    except NameError:  # not under a named seed vmap
        return done


def stopping_chunks(env, params, hooks_for: Callable, num_steps: int, block: int = 1):
    """``run_chunk`` of a learner whose episodes are :func:`run_episode` with the hooks
    ``hooks_for(inputs)`` and stop once every agent is done (:func:`segment`); each episode's
    output is its metrics."""

    def episode(carry, key, inputs):
        carry, metrics, *_ = run_episode(env, params, hooks_for(inputs), carry, key, num_steps,
                                         block=block, stop_early=segment(num_steps, block))
        return carry, metrics

    return episode_chunks(episode)


def episode_chunks(episode: Callable):
    """``episode(carry, key, inputs) -> (carry, out)`` -> ``run_chunk(carry, keys [C], inputs)``,
    a scan over a chunk of episodes."""

    def run_chunk(carry, keys, inputs=None):
        return jax.lax.scan(lambda c, k: episode(c, k, inputs), carry, keys)

    return run_chunk


def drive(
    init,
    run_chunk,
    keys,
    episodes: int,
    chunk: int,
    inputs=None,
    progress=None,
    keep=None,
    resume=None,
    checkpoint=None,
):
    """Run ``episodes`` episodes for K seeds at once (``vmap`` over a leading seed axis).

    ``keys [K]``: one stream key per seed (:func:`phase_key`); ``inputs``: a pytree with a
    leading seed axis (behaviors, the message-loss probability, ...) given to ``init`` and to
    every chunk. ``init(key, inputs) -> carry``; ``run_chunk(carry, keys [C], inputs) ->
    (carry, out)`` with ``out`` stacked over the chunk's episodes.
    ``progress(done, total, out)`` runs between chunks.
    Returns ``(carries [K, ...], outputs concatenated along the episode axis 1)``; with
    ``keep(out, first_episode)`` the outputs are instead the list of what ``keep`` returned for
    each chunk (for outputs that are reduced on the host as they arrive).
    ``checkpoint(carries, parts, done)`` runs after every chunk; ``resume=(carries, parts,
    done)`` continues from what it was given (``done`` a chunk boundary), so a resumed drive
    computes exactly what an uninterrupted one does."""
    if episodes < 1 or chunk < 1:
        raise ValueError(f"episodes and chunk must be >= 1, got {episodes}, {chunk}")
    split = jax.vmap(lambda k: run_keys(k, episodes))(jnp.asarray(keys))
    k_init, k_eps = split
    if resume is None:
        carries, parts, first = jax.jit(jax.vmap(init))(k_init, inputs), [], 0
    else:
        carries, parts, first = resume
        parts = list(parts)
    step = _compiled_chunk(run_chunk)
    for start in range(first, episodes, chunk):
        ks = k_eps[:, start : start + chunk]
        carries, out = step(carries, ks, inputs)
        out = jax.device_get(out)
        parts.append(keep(out, start) if keep else out)
        if checkpoint:
            checkpoint(carries, parts, start + ks.shape[1])
        if progress:
            progress(start + ks.shape[1], episodes, out)
    if keep:
        return carries, parts
    return carries, join(parts)


def join(parts):
    """Chunk outputs ``[K, C, ...]`` joined along the episode axis."""
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=1), *parts)


def init_shapes(init, keys, inputs=None):
    """The structure of ``vmap(init)``'s carries without computing them (to reload leaves)."""
    k_init = jax.vmap(lambda k: run_keys(k, 1)[0])(jnp.asarray(keys))
    return jax.eval_shape(jax.vmap(init), k_init, inputs)


_CHUNKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _compiled_chunk(run_chunk):
    """One jitted, seed-vmapped program per ``run_chunk`` (so repeated drives reuse it)."""
    if run_chunk not in _CHUNKS:
        _CHUNKS[run_chunk] = jax.jit(jax.vmap(run_chunk, axis_name=SEED_AXIS))
    return _CHUNKS[run_chunk]


def stack(trees):
    """Stack pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def unstack(tree, i: int):
    """The i-th entry of a pytree stacked on a leading axis."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)
