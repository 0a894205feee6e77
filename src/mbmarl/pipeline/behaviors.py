"""The behavior-set artifact that the online phase loads.

A folder with
- ``behaviors.npz``: the n behavior Q-networks stacked on a leading axis (``q/...`` leaves), the
  shared generative model G (``g/...``) and the plain BCQ network (``bcq/...``, the ablation);
- ``behaviors.json``: ``format`` ("mbmarl.behaviors"), ``version``, ``tau``, the behaviors'
  pool indices, rewards, KLV and KL matrix, the whole pool's rewards and which models passed
  the reward filter, and provenance (dataset folder and hash, environment, configs, seed).
A behavior acts by eq. 1: argmax over the G-admitted actions of its Q-network.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos.bcq import bcq_act
from mbmarl.algos.registry import BCQ
from mbmarl.artifacts.folders import atomic_folder, read_json_dict, write_json
from mbmarl.artifacts.treeio import load_trees, save_trees
from mbmarl.core.nets import apply_mlp
from mbmarl.support.errors import InputError

FORMAT = "mbmarl.behaviors"
PLAIN = BCQ  # the plain BCQ network's key in the artifact: the algorithm's name
VERSION = 1


@dataclass
class BehaviorSet:
    q: dict  # stacked MLP params, leading axis n
    g: dict  # MLP params of G
    bcq: dict  # plain BCQ Q-network (no noise, no filter)
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(jax.tree_util.tree_leaves(self.q)[0].shape[0])

    @property
    def tau(self) -> float:
        return float(self.info["tau"])

    def arrays(self) -> dict:
        """What acting needs, as a pytree (stackable over seeds, vmappable): the behaviors
        ``q``, the shared ``g``, the plain BCQ network ``bcq``, ``tau`` and each behavior's
        filter ``score``."""
        return {
            "q": self.q,
            "g": self.g,
            PLAIN: self.bcq,
            "tau": jnp.asarray(self.tau, jnp.float32),
            "score": jnp.asarray(self.scores, jnp.float32),
        }

    @property
    def scores(self) -> list[float]:
        """The filter's score of each behavior (the paper's: mean per-agent return); zeros for
        a set made without the filter."""
        got = self.info.get("scores") or self.info.get("rewards")
        return [float(x) for x in got] if got else [0.0] * self.n

    def behavior(self, i: int) -> dict:
        return jax.tree_util.tree_map(lambda x: x[i], self.q)

    def act(self, i, obs):
        """Actions of behavior ``i`` (may be traced) for observations ``[..., D]``."""
        q_i = jax.tree_util.tree_map(lambda x: jnp.take(x, i, axis=0), self.q)
        return bcq_act(q_i, self.g, obs, self.tau)


def save_behaviors(bs: BehaviorSet, out) -> Path:
    with atomic_folder(out) as tmp:
        save_trees(tmp / "behaviors.npz", q=bs.q, g=bs.g, **{PLAIN: bs.bcq})
        write_json(tmp / "behaviors.json", {"format": FORMAT, "version": VERSION, **bs.info})
    return Path(out)


def load_behaviors(path) -> BehaviorSet:
    path = Path(path)
    meta, data = path / "behaviors.json", path / "behaviors.npz"
    if not meta.exists() or not data.exists():
        raise InputError(f"{path}: not a behavior set (needs behaviors.json, behaviors.npz)")
    info = read_json_dict(meta, FORMAT, "behavior set")
    q, g, bcq = load_trees(data, "q", "g", PLAIN)
    bs = BehaviorSet(q, g, bcq, info)
    _check(bs, path)
    return bs


def _check(bs: BehaviorSet, path) -> None:
    """Everything acting relies on: tau in [0, 1], finite weights, MLPs whose shapes agree."""
    tau = bs.info.get("tau")
    if isinstance(tau, bool) or not isinstance(tau, int | float) or not 0 <= tau <= 1:
        raise InputError(f"{path}: tau must be a number in [0, 1], got {tau!r}")
    for name, tree in (("q", bs.q), ("g", bs.g), (PLAIN, bs.bcq)):
        if not isinstance(tree, dict) or not isinstance(tree.get("layers"), list):
            raise InputError(f"{path}: behaviors.npz has no MLP {name!r}")
        _check_mlp(tree, name, 1 if name == "q" else 0, path)
        for x in jax.tree_util.tree_leaves(tree):
            if not np.isfinite(np.asarray(x)).all():
                raise InputError(f"{path}: the weights of {name!r} hold NaN or inf")
    n = bs.n
    if n < 1:
        raise InputError(f"{path}: behaviors.npz holds no behaviors (q has 0 networks)")
    for key in ("scores", "rewards", "chosen"):
        got = bs.info.get(key)
        if got is None:
            continue
        if not isinstance(got, list) or len(got) != n or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            for v in got
        ):
            raise InputError(f"{path}: behaviors.json {key} must be {n} finite numbers (one "
                              f"per behavior), got {repr(got)[:60]}")
    try:
        obs = jnp.zeros((1, mlp_in_dim(bs.g)))
        shapes = {
            "g": apply_mlp(bs.g, obs).shape,
            PLAIN: apply_mlp(bs.bcq, obs).shape,
            "q": jax.vmap(lambda q: apply_mlp(q, obs))(bs.q).shape[1:],
        }
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise InputError(f"{path}: behavior networks of inconsistent shapes ({exc})") from None
    if len(set(shapes.values())) != 1:
        raise InputError(f"{path}: behavior networks of inconsistent shapes {shapes}")


def _check_mlp(tree: dict, name: str, lead: int, path) -> None:
    """``tree["layers"]``: a non-empty list of ``{"w": [..., i, o], "b": [..., o]}`` (``lead``
    leading stacking axes, the same on every array), each layer's ``i`` the last's ``o``."""
    layers = tree["layers"]
    if not layers:
        raise InputError(f"{path}: MLP {name!r} has no layers")
    stack, width = None, None
    for i, layer in enumerate(layers):
        if not isinstance(layer, dict) or set(layer) != {"w", "b"}:
            got = sorted(layer) if isinstance(layer, dict) else type(layer).__name__
            raise InputError(f"{path}: MLP {name!r} layer {i} must hold w and b, has {got}")
        w, b = layer["w"], layer["b"]
        if w.ndim != lead + 2 or b.ndim != lead + 1:
            raise InputError(f"{path}: MLP {name!r} layer {i} has w {list(w.shape)}, b "
                              f"{list(b.shape)}: not a layer" + (" stack" if lead else ""))
        if stack is None:
            stack = w.shape[:lead]
        if w.shape[:lead] != stack or b.shape[:lead] != stack or b.shape[-1] != w.shape[-1]:
            raise InputError(f"{path}: MLP {name!r} layer {i}: w {list(w.shape)} and b "
                              f"{list(b.shape)} do not agree")
        if width is not None and w.shape[-2] != width:
            raise InputError(f"{path}: MLP {name!r} layer {i} takes {w.shape[-2]} inputs, "
                              f"the layer before gives {width}")
        width = w.shape[-1]
        if min(w.shape[lead:]) < 1:
            raise InputError(f"{path}: MLP {name!r} layer {i} is empty {list(w.shape)}")
    scale = tree.get("scale")
    want = [*stack, layers[0]["w"].shape[-2]]
    if not hasattr(scale, "shape") or list(scale.shape) != want:
        got = list(scale.shape) if hasattr(scale, "shape") else scale
        raise InputError(f"{path}: MLP {name!r} needs an input scale {want}, has {got}")


def check_fits(bs: BehaviorSet, env, what) -> None:
    """The behaviors read the environment's observations and give its actions."""
    d, a = mlp_in_dim(bs.g), int(bs.g["layers"][-1]["b"].shape[-1])
    if (d, a) != (env.obs_dim, env.num_actions):
        raise InputError(
            f"{what}: behaviors for obs {d} / {a} actions do not fit the environment "
            f"(obs {env.obs_dim}, {env.num_actions} actions)"
        )


def mlp_in_dim(params) -> int:
    return int(params["layers"][0]["w"].shape[0])


def behavior_action_distributions(bs, env, states: int, seed: int = 0):
    """Fig. 4(a): each behavior's greedy action frequencies over ``states`` sampled states."""
    from mbmarl.algos.behavior_filter import sample_test_states

    s = sample_test_states(env, env.default_params(), jax.random.PRNGKey(seed), states)
    acts = np.asarray(jax.vmap(lambda i: bs.act(i, s))(np.arange(bs.n)))
    return np.stack([np.bincount(a, minlength=env.num_actions) / len(a) for a in acts])
