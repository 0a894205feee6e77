"""Environments by name, from a frozen :class:`EnvSpec` stored in datasets, behavior sets and
run folders (as a JSON dict).

A spec names the environment, the number of agents, the step limit and, for the plume
environment, the field file (absolute path; ``None``: the built-in default field), its hash and
the step size, detection range and wall rule. :func:`make_env` builds the environment and
attaches the spec with the field's hash filled in (``env.spec``); rebuilding from a recorded
spec checks that the field file still has the recorded hash, so a run never silently uses a
different field.

Each environment declares its capabilities: ``"concentration"`` when its observation is
(position, concentration reading), which the model-based searchers need. The algorithm
registry checks them before any work starts.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import INT_LIMIT, InputError


@dataclass(frozen=True)
class EnvSpec:
    env: str = "plume"
    agents: int = 4
    max_steps: int = MAX_STEPS
    field: str | None = None
    field_hash: str | None = None
    step_size: float | None = None
    detection_range: float | None = None
    wall: str | None = None  # None: the paper's rule, "clip" (see mbmarl.envs.plume.WALLS)
    split: str | None = None  # plume-family: the family's split (train, heldout)
    # source-tracking worlds: OTTO's dimensionless physics (None: OTTO's default, 2.0)
    lambda_over_dx: float | None = None
    R_dt: float | None = None

    @property
    def capabilities(self) -> frozenset:
        return ENVS[self.env].capabilities

    def to_dict(self) -> dict:
        # the wall rule came after 0.2.0: written only when set, so every spec recorded before
        # it (datasets, run folders, reproduction cells and their keys) stays what it was
        out = dataclasses.asdict(self)
        for late in ("wall", "split", "lambda_over_dx", "R_dt"):  # after 0.2.0 too
            if out[late] is None:
                del out[late]
        return out

    @classmethod
    def from_dict(cls, data, what: str = "environment spec") -> EnvSpec:
        if isinstance(data, EnvSpec):
            return data
        if not isinstance(data, dict):
            raise InputError(f"{what} must be a mapping, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{what}: unknown key(s) {unknown}")
        kinds = {
            "env": str,
            "field": str,
            "field_hash": str,
            "step_size": float,
            "detection_range": float,
            "wall": str,
            "split": str,
            "lambda_over_dx": float,
            "R_dt": float,
        }
        for key, kind in kinds.items():
            v = data.get(key)
            number = isinstance(v, int | float) and not isinstance(v, bool)
            if v is not None and not (isinstance(v, str) if kind is str else number):
                raise InputError(f"{what}: {key} must be {'text' if kind is str else 'a number'}")
        return env_spec(
            data.get("env", "plume"),
            data.get("field"),
            data.get("agents", 4),
            data.get("max_steps", MAX_STEPS),
            data.get("step_size"),
            data.get("detection_range"),
            field_hash=data.get("field_hash"),
            wall=data.get("wall"),
            split=data.get("split"),
            lambda_over_dx=data.get("lambda_over_dx"),
            R_dt=data.get("R_dt"),
        )


@dataclass(frozen=True)
class EnvEntry:
    build: Callable  # (spec) -> env
    capabilities: frozenset = frozenset()
    plume_options: bool = False  # takes field, step_size, detection_range, wall
    single_agent: bool = False
    family: bool = False  # its field is a field family folder, with a split
    tracking: bool = False  # OTTO's source-tracking POMDP: takes lambda_over_dx, R_dt


def _plume(spec: EnvSpec):
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.fields import resolve_field

    fld = resolve_field(spec.field)
    if spec.field_hash and spec.field_hash != fld.digest:
        raise InputError(
            f"field {spec.field or 'default'} has changed since it was "
            f"recorded (hash {fld.digest} != {spec.field_hash})"
        )
    env = PlumeEnv(
        fld,
        spec.agents,
        max_steps=spec.max_steps,
        step_size=spec.step_size,
        detection_range=spec.detection_range,
        wall=spec.wall or "clip",
    )
    return env, dataclasses.replace(spec, field_hash=fld.digest)


def _plume_family(spec: EnvSpec):
    import hashlib

    from mbmarl.envs.plume_family import PlumeBankEnv
    from mbmarl.fields.family import load_family

    _, fields = load_family(spec.field, spec.split)
    digest = hashlib.sha256("".join(f.digest for f in fields).encode()).hexdigest()[:16]
    if spec.field_hash and spec.field_hash != digest:
        raise InputError(f"field family {spec.field} ({spec.split}) has changed since it was "
                          f"recorded (hash {digest} != {spec.field_hash})")
    env = PlumeBankEnv(fields, spec.agents, max_steps=spec.max_steps, step_size=spec.step_size,
                       detection_range=spec.detection_range, wall=spec.wall or "clip")
    return env, dataclasses.replace(spec, field_hash=digest)


def _grid(spec: EnvSpec):
    from mbmarl.envs.grid import GridEnv

    return GridEnv(spec.agents, max_steps=spec.max_steps), spec


def _two_region(scenario: str):
    def build(spec: EnvSpec):
        from mbmarl.envs.two_region import make_two_region_env

        return make_two_region_env(scenario, max_steps=spec.max_steps), spec

    return build


def _tracking(ndim: int):
    def build(spec: EnvSpec):
        from mbmarl.envs.source_tracking import SourceTrackingEnv

        physics = {k: v for k, v in (("lambda_over_dx", spec.lambda_over_dx),
                                     ("R_dt", spec.R_dt)) if v is not None}
        return SourceTrackingEnv(spec.agents, ndim, max_steps=spec.max_steps, **physics), spec

    return build


CONCENTRATION = frozenset({"concentration"})
HITS = CONCENTRATION | {"hits"}  # (position, hits) under Vergassola's Poisson model
ONE_FIELD = CONCENTRATION | {"one-field"}  # a single known map (a belief over it: infotaxis)
ENVS: dict[str, EnvEntry] = {
    "plume": EnvEntry(_plume, ONE_FIELD, plume_options=True),
    "plume-family": EnvEntry(_plume_family, CONCENTRATION, plume_options=True, family=True),
    "grid": EnvEntry(_grid),
    "two-region-blue": EnvEntry(_two_region("blue"), ONE_FIELD, single_agent=True),
    "two-region-green": EnvEntry(_two_region("green"), ONE_FIELD, single_agent=True),
    "source-tracking": EnvEntry(_tracking(2), HITS, tracking=True),  # OTTO's world, 2-D
    "source-tracking-1d": EnvEntry(_tracking(1), HITS, tracking=True),
    "source-tracking-3d": EnvEntry(_tracking(3), HITS, tracking=True),
}
ENV_NAMES = tuple(ENVS)


def env_spec(
    name="plume",
    field=None,
    agents=4,
    max_steps=MAX_STEPS,
    step_size=None,
    detection_range=None,
    field_hash=None,
    wall=None,
    split=None,
    lambda_over_dx=None,
    R_dt=None,
) -> EnvSpec:
    """A checked spec (the field path made absolute, so it reloads from any directory)."""
    if name not in ENVS:
        raise InputError(f"unknown environment {name!r} (choose from {', '.join(ENV_NAMES)})")
    entry = ENVS[name]
    if entry.family:
        from mbmarl.fields.family import SPLITS

        if not field:
            raise InputError(f"--env {name} needs --field, a field family folder "
                              "(mbmarl field family)")
        split = "train" if split is None else split
        if split not in SPLITS:
            raise InputError(f"unknown split {split!r} (choose from {', '.join(SPLITS)})")
    elif split is not None:
        raise InputError("--split applies to --env plume-family only")
    if not entry.plume_options and field:
        raise InputError("--field applies to the plume environment only")
    if not entry.plume_options and (step_size is not None or detection_range is not None):
        raise InputError("--step-size and --detection-range apply to the plume environment only")
    if wall is not None:
        from mbmarl.envs.plume import check_wall

        if not entry.plume_options:
            raise InputError("--wall applies to the plume environment only")
        check_wall(wall)
    if entry.single_agent and agents != 1:
        raise InputError("the two-region field experiment has a single agent (--agents 1)")
    for what, v in (("agents", agents), ("max_steps", max_steps)):
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v < INT_LIMIT:
            raise InputError(f"environment {what} must be an integer in 1..2**31-1, got {v!r}")
    for what, v in (("step_size", step_size), ("detection_range", detection_range)):
        if v is not None and not math.isfinite(v):
            raise InputError(f"environment {what} must be finite, got {v!r}")
    if (lambda_over_dx is not None or R_dt is not None) and not entry.tracking:
        raise InputError("lambda_over_dx and R_dt apply to the source-tracking worlds only")
    if entry.tracking:
        from mbmarl.envs.source_tracking import check_physics

        lambda_over_dx, R_dt = check_physics(lambda_over_dx, R_dt)
    return EnvSpec(
        env=name,
        agents=int(agents),
        max_steps=int(max_steps),
        field=str(Path(field).resolve()) if field else None,
        field_hash=field_hash if entry.plume_options else None,
        step_size=step_size,
        detection_range=detection_range,
        wall=None if wall == "clip" else wall,  # the paper's rule is recorded as no rule
        split=split,
        lambda_over_dx=lambda_over_dx,
        R_dt=R_dt,
    )


_BUILT: dict = {}


def make_env(spec):
    """Build the environment of a spec (an :class:`EnvSpec` or its dict); ``env.spec`` is the
    spec with the field's hash recorded. The same resolved spec (field hash included) gives
    the same environment object: environments are immutable, and the compiled programs that
    take one as a static argument are then reused across runs in one process (a sweep)."""
    spec = EnvSpec.from_dict(spec)
    env, spec = ENVS[spec.env].build(spec)
    if spec in _BUILT:
        return _BUILT[spec]
    env.spec = spec
    if len(_BUILT) >= 64:
        _BUILT.pop(next(iter(_BUILT)))
    _BUILT[spec] = env
    return env
