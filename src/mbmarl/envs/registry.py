"""Environments by name, from a JSON-able spec stored in datasets, behavior sets and run folders.

A spec: ``{"env": name, "agents": n, "max_steps": T, "field": path or None (default field),
"field_hash": digest, "step_size": ..., "detection_range": ...}``. Rebuilding checks the field
file still has the recorded hash, so a run never silently uses a different field.
"""

from __future__ import annotations

from pathlib import Path

from mbmarl.errors import MbmarlError

ENV_NAMES = ("plume", "grid", "two-region-blue", "two-region-green")


def env_spec(
    name="plume", field=None, agents=4, max_steps=1000, step_size=None, detection_range=None
) -> dict:
    if name not in ENV_NAMES:
        raise MbmarlError(f"unknown environment {name!r} (choose from {', '.join(ENV_NAMES)})")
    if field and name != "plume":
        raise MbmarlError("--field applies to the plume environment only")
    if name != "plume" and (step_size is not None or detection_range is not None):
        raise MbmarlError("--step-size and --detection-range apply to the plume environment only")
    if name.startswith("two-region") and agents != 1:
        raise MbmarlError("the two-region field experiment has a single agent (--agents 1)")
    spec = {"env": name, "agents": int(agents), "max_steps": int(max_steps)}
    if name == "plume":
        spec.update(
            # absolute, so a dataset or run folder reloads from any working directory
            field=str(Path(field).resolve()) if field else None,
            step_size=step_size,
            detection_range=detection_range,
        )
    return spec


def make_env(spec: dict):
    from mbmarl.envs.grid import GridEnv
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.envs.two_region import make_two_region_env
    from mbmarl.fields import resolve_field

    name = spec.get("env")
    if name == "plume":
        fld = resolve_field(spec.get("field"))
        if spec.get("field_hash") and spec["field_hash"] != fld.digest:
            raise MbmarlError(
                f"field {spec.get('field') or 'default'} has changed since it was "
                f"recorded (hash {fld.digest} != {spec['field_hash']})"
            )
        env = PlumeEnv(
            fld,
            spec["agents"],
            max_steps=spec["max_steps"],
            step_size=spec.get("step_size"),
            detection_range=spec.get("detection_range"),
        )
        spec["field_hash"] = fld.digest
        return env
    if name == "grid":
        return GridEnv(spec["agents"], max_steps=spec["max_steps"])
    if name in ("two-region-blue", "two-region-green"):
        return make_two_region_env(name.removeprefix("two-region-"), max_steps=spec["max_steps"])
    raise MbmarlError(f"unknown environment {name!r} in spec")
