"""A searcher that reads a belief (ours, issue 22): the recurrent policy of
:mod:`mbmarl.algos.recurrent`, fed with the agent's Bayesian belief about the source instead of
its raw observation.

OTTO (Loisy & Eloy 2022) trains its policies on the belief centred on the agent: a belief is
what a searcher knows however the plume it met looked, so a policy over it has a chance on
plumes it was not trained on, where one over raw readings learns where the training plumes'
sources lie (docs/pipeline.md). The belief is infotaxis's with the plume inferred, never the
oracle (:mod:`mbmarl.algos.plume_belief`: K hypotheses of the physics drawn from infotaxis's
broad prior, a source cell on a coarse grid, outlier-robust likelihood, "not found here" from
the agent's own position, the readings of the others fused as they arrive over the lossy link,
each place's reading fused once per agent).

**What the policy sees**, per agent and step:

- the source's marginal belief on an egocentric image: ``view_bins`` x ``view_bins``
  horizontal bins of ``view_spacing`` metres centred on the agent (OTTO's centring), summed
  over height, as the square root of each bin's mass (a peak and a flat prior then differ by
  about 10, not 1000). The default, 11 bins of 20 m, spans twice a 100 m box, so the whole
  belief is in view wherever the agent is; on a larger box the mass beyond the image is
  counted in its edge bins (that direction, far). The image's size does not depend on the
  box: a policy trained on one box acts on another;
- the belief's mean height above the agent (over the box's height), its entropy (over the
  log of the cell count), the reading (log, 0 below 1e-5 of the field's maximum, 1 at it) and
  the agent's height (over the box's). Not its horizontal position: with it, a policy
  learns where the training plumes' sources lay (tuning seed 390, docs/pipeline.md); the
  image shows the box's edges anyway (no belief beyond them).

**Fused once per place**: a reading is marked on a lattice of the environment's step over the
box (the places an agent can stand on a generated field; on an irregular cloud two points in
one lattice cell count as one place) instead of the field's own points, so one encoder serves
every field of a bank.

Training and the network are the recurrent policy's (one GRU for every agent, recurrent PPO);
this module is the encoder and the config (``[belief-input]``: the recurrent policy's fields
and the belief's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from mbmarl.algos import plume_belief as pb
from mbmarl.algos import recurrent, registry
from mbmarl.algos.infotaxis import (
    InfotaxisConfig,
    cell_axes,
    cell_count,
    fresh_records,
    normalize,
)
from mbmarl.algos.recurrent import Encoder, RecurrentConfig
from mbmarl.algos.registry import Algorithm
from mbmarl.core.comm import arrivals
from mbmarl.support.errors import InputError, require

READING_FLOOR = 1e-5  # relative to the field's maximum: the reading feature's 0
MAX_LATTICE = 4_000_000  # places marked per agent
MAX_BELIEF = 2_000_000  # hypotheses x cells per agent (infotaxis's limit)
EXTRA = 4  # features after the image: height of the belief, entropy, reading, own height


@dataclass(frozen=True)
class BeliefInputConfig(RecurrentConfig):
    section: ClassVar[str] = registry.BELIEF_INPUT
    hypotheses: int = 27  # K plume hypotheses (infotaxis's default prior box)
    belief_spacing: float = 10.0  # metres between candidate source cells
    view_spacing: float = 20.0  # metres: a bin of the egocentric image
    view_bins: int = 11  # bins a side (odd): 11 of 20 m see all of a 100 m box from anywhere
    sigma: float = 1.0  # infotaxis's likelihood
    outlier: float = 0.05

    def validate(self):
        super().validate()
        fin = lambda v: math.isfinite(v) and v > 0  # noqa: E731
        require({"belief_spacing": fin(self.belief_spacing),
                 "view_spacing": fin(self.view_spacing),
                 "view_bins": int(self.view_bins) >= 1 and int(self.view_bins) % 2 == 1},
                registry.BELIEF_INPUT, obj=self)
        self.infotaxis().validate()

    def infotaxis(self) -> InfotaxisConfig:
        """The belief's settings as infotaxis's (its prior, its checks)."""
        # its encoder and bundles were built on the model relative to the field's maximum
        return InfotaxisConfig(hypotheses=int(self.hypotheses), sigma=self.sigma,
                               outlier=self.outlier, belief_spacing=self.belief_spacing,
                               amplitude="prior")


def box_extent(env) -> np.ndarray:
    """The box's size: of the field, or of a bank's (shared) fields."""
    fld = getattr(env, "field", None) or env.fields[0]
    return np.asarray(fld.extent, np.float64)


def encoder_constants(env, cfg: BeliefInputConfig | None = None) -> dict:
    """Everything the encoder computes with, as numpy arrays: what a bundle carries, so the
    robot's numpy encoder (:mod:`mbmarl.deploy.belief_runtime`) and this one read the same."""
    cfg = cfg or BeliefInputConfig()
    cfg.validate()
    ext, step = box_extent(env), float(env.step_size)
    # sizes counted in Python ints before any array is built (an int64 product can wrap)
    k, c = int(cfg.hypotheses), cell_count(ext, cfg.belief_spacing)
    if k * c > MAX_BELIEF:
        raise InputError(f"{registry.BELIEF_INPUT}: a belief of {k:,} hypotheses x {c:,} "
                          f"cells at spacing {cfg.belief_spacing:g} is too large (limit "
                          f"{MAX_BELIEF:,}); raise belief_spacing or lower hypotheses")
    places = cell_count(ext, step)
    if places > MAX_LATTICE:
        raise InputError(f"{registry.BELIEF_INPUT}: {places:,} places of "
                          f"{step:g} m in the box are too many to mark (limit {MAX_LATTICE:,})")
    lattice = np.round(ext / step).astype(np.int64) + 1
    axes = cell_axes(ext, cfg.belief_spacing)
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), 0).reshape(3, -1)
    model = pb.plume_arrays(cells, 0.5 * step, pb.draw(cfg.infotaxis().prior(),
                                                      int(cfg.hypotheses)),
                            cfg.sigma, cfg.outlier, 1)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return {
        **{k: model[k] for k in ("cells", "r_min", "wind", "decay", "log_q", "log_tau",
                                 "sigma", "outlier", "log_bg_pos")},
        "step": f32(step), "lattice": lattice,
        "half": np.full(2, (int(cfg.view_bins) - 1) // 2, np.int64),
        "view_spacing": f32(cfg.view_spacing), "detect2": f32(float(env.detection_range) ** 2),
        "height": f32(ext[2] if ext[2] > 0 else 1.0),
    }


BELIEF_SETTINGS = ("hypotheses", "belief_spacing", "view_spacing", "view_bins", "sigma",
                   "outlier")  # what builds the constants for a box (a bundle records them)


def belief_settings(cfg: BeliefInputConfig | None) -> dict:
    cfg = cfg or BeliefInputConfig()
    return {k: getattr(cfg, k) for k in BELIEF_SETTINGS}


def feature_dim(consts: dict) -> int:
    return int((2 * consts["half"] + 1).prod()) + EXTRA


def belief_encoder(env, cfg: BeliefInputConfig | None = None) -> Encoder:
    return encoder_from(encoder_constants(env, cfg))


def encoder_from(consts: dict) -> Encoder:
    """The JAX encoder over :func:`encoder_constants`."""
    cells = consts["cells"]
    k, c = consts["log_q"].shape[0], cells.shape[1]
    model = pb.Plume(jnp.asarray(cells), *(jnp.asarray(consts[f]) for f in (
        "r_min", "wind", "decay", "log_q", "log_tau", "sigma", "outlier")),
        jnp.zeros(2), jnp.asarray(consts["log_bg_pos"]))
    lattice, half = consts["lattice"], consts["half"]
    bins = 2 * half + 1
    step, view = float(consts["step"]), float(consts["view_spacing"])
    stride = jnp.asarray([lattice[1] * lattice[2], lattice[2], 1], jnp.int32)
    cells_j = jnp.asarray(cells)

    def place(pos):
        ijk = jnp.clip(jnp.round(pos / step).astype(jnp.int32), 0, jnp.asarray(lattice - 1))
        return (ijk * stride).sum(-1)

    def features(logb, x, y):
        lm = normalize(logsumexp(logb, axis=0))  # [C] the source's marginal
        mass = jnp.exp(lm)
        ij = jnp.round((cells_j[:2] - x[:2, None]) / view).astype(jnp.int32)
        ij = jnp.clip(ij, -jnp.asarray(half)[:, None], jnp.asarray(half)[:, None])
        flat = (ij[0] + half[0]) * bins[1] + ij[1] + half[1]
        image = jax.ops.segment_sum(mass, flat, num_segments=int(bins.prod()))
        dz = (mass * (cells_j[2] - x[2])).sum() / consts["height"]
        entropy = -(mass * lm).sum() / max(math.log(c), 1.0)
        reading = jnp.log(jnp.maximum(y, READING_FLOOR) / READING_FLOOR) / -math.log(READING_FLOOR)
        return jnp.concatenate([jnp.sqrt(image),
                                jnp.stack([dz, entropy, reading, x[2] / consts["height"]])])

    def init(key, obs):
        n = obs.shape[0]
        logb = jnp.full((n, k, c), -math.log(k * c), jnp.float32)
        return logb, jnp.zeros((n, int(np.prod(lattice))), bool)

    def step_fn(key, s, obs, p):
        logb, visited = s
        n = obs.shape[0]
        pos, y = obs[:, :3], obs[:, 3]
        arrived = arrivals(key, n, p)
        idx = place(pos)
        use = fresh_records(arrived, idx, visited)  # [receiver, sender]
        ll = jax.vmap(lambda x, v: pb.log_likelihood(model, x, v))(pos, y)  # [sender, K, C]
        logb = logb + jnp.einsum("rs,skc->rkc", use.astype(ll.dtype), ll)

        def rule_out(lb, x):  # not found within the detection range of the agent's own place
            d = cells_j - x[:, None]
            return normalize(jnp.where(((d * d).sum(0) <= consts["detect2"])[None], -1e30, lb))

        logb = jax.vmap(rule_out)(logb, pos)
        visited = visited.at[jnp.arange(n)[:, None], idx[None, :]].max(use)
        return (logb, visited), jax.vmap(features)(logb, pos, y)

    dim = feature_dim(consts)
    return Encoder(dim, np.ones(dim, np.float32), init, step_fn)


def memory_bytes(env, cfg: BeliefInputConfig | None, trials: int) -> float:
    """Evaluation vmapped over trials: each agent's belief and its marks of places."""
    cfg = cfg or BeliefInputConfig()
    ext = box_extent(env)
    cells = cell_count(ext, cfg.belief_spacing)
    places = cell_count(ext, float(env.step_size))
    return float(trials) * env.num_agents * (3 * 4.0 * cfg.hypotheses * cells + places)


ALGORITHMS = [
    Algorithm(
        name=registry.BELIEF_INPUT,
        bundle="policy",
        summary="ours: the recurrent policy over each agent's belief about the source (the "
                "plume inferred), readings shared over the lossy link",
        config=BeliefInputConfig,
        needs=frozenset({"concentration", "comm"}),
        make_trainer=lambda env, params, cfg: recurrent.make_recurrent(
            env, params, cfg or BeliefInputConfig(), belief_encoder(env, cfg)),
        params=lambda carry: carry.params,
        controller=lambda params, inputs, cfg, env: recurrent.controller(
            params, belief_encoder(env, cfg), inputs.loss()),
        default=False,  # ours, not a method of the paper
        memory=memory_bytes,
    )
]
