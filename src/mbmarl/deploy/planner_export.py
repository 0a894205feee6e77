"""A model-based searcher as a policy bundle with no model (``algorithm: infotaxis`` or
``gradient``, :data:`mbmarl.deploy.policy_bundle.PLANNERS`): the constants its numpy runtime
(:mod:`mbmarl.deploy.infotaxis_runtime`, :mod:`mbmarl.deploy.gradient_runtime`) needs to fly
where the compiled searcher flies, taken from what the compiled searcher builds (one source).

Infotaxis's ``weights.npz`` holds ``infotaxis/...``: the plume model on the belief's cells
(:class:`mbmarl.algos.plume_belief.Plume`'s fields), the field's points, the moves and the
lookup table that snaps a position to a point, and the moves from every point to every cell
(space-aware with ``distance = moves``); ``bundle.json``'s ``planner`` holds the settings
(hypotheses planned on, bins, the release integrated out or not, the objective) and
``infotaxis_config`` its options (to rebuild it for another field). Gradient ascent's holds
``gradient/moves``. Neither learns anything: the bundle is the world's map, the robot's moves
and the searcher's options."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from mbmarl.support.errors import InputError
from mbmarl.support.names import BELIEF_VALUE, GRADIENT, INFOTAXIS, TRACKING_INFOTAXIS

STATE = ("each agent's own observation (position in the box's frame, reading in the sensor's "
         "units); infotaxis also fuses the states the others send")


def planner_constants(env, section) -> tuple[dict, dict]:
    """``(constants, settings)`` of the infotaxis ``section`` configures in ``env``."""
    from mbmarl.algos.infotaxis import InfotaxisConfig, build_model
    from mbmarl.algos.infotaxis_config import BEFORE_DETECTION

    cfg = section or InfotaxisConfig()
    m = build_model(env, cfg)
    if m.cast != BEFORE_DETECTION[0]:  # planning from the first step, the default
        raise InputError(f"{INFOTAXIS}: before_detection = {m.cast} has no robot runtime yet "
                          f"(export the default, before_detection = {BEFORE_DETECTION[0]})")
    if m.misfit is not None:
        raise InputError(f"{INFOTAXIS}: on_misfit = {GRADIENT} has no robot runtime yet "
                          f"(export the default, on_misfit = {INFOTAXIS})")
    p = m.env_params
    consts = dict(m.plume._asdict())
    consts |= {"points": p.points, "moves": p.moves, "step_size": p.step_size,
               "upper": p.upper, "detect2": np.float32(p.detection_range) ** 2,
               "lut_shape": p.lut_shape, "cell": p.cell, "table": p.table}
    if m.reach is not None:
        consts["reach"] = m.reach
    consts = {k: np.asarray(v, np.float32) for k, v in consts.items()}  # 0-d arrays, as loaded
    settings = {"plan": int(m.plan), "bins": int(m.bins), "marginal": bool(m.marginal),
                "space_aware": bool(cfg.space_aware), "aware_offset": float(m.aware_offset),
                "stay": bool(m.stay)}
    return consts, settings


def tracking_constants(algorithm: str, env, section) -> tuple[dict, dict]:
    """``(constants, settings)`` of a searcher of OTTO's source-tracking world: the world's hit
    table and moves, and the belief-value searcher's trained network (``section.model``)."""
    from mbmarl.algos import tracking_infotaxis as T

    if not hasattr(env, "Ngrid"):
        raise InputError(f"{algorithm} searches OTTO's source-tracking worlds only (--env "
                          "source-tracking, -1d, -3d)")
    moves = np.zeros((env.num_actions, 3), np.float32)
    moves[np.arange(env.num_actions), np.arange(env.num_actions) // 2] = \
        2 * (np.arange(env.num_actions) % 2) - 1
    consts = {"table": np.asarray(env.default_params().hit_table, np.float32), "moves": moves}
    if algorithm == BELIEF_VALUE:
        from mbmarl.algos.belief_value import load_model
        from mbmarl.algos.belief_value_config import BeliefValueConfig

        params = load_model((section or BeliefValueConfig()).model, env)
        consts["value"] = {"scale": np.asarray(params["scale"], np.float32),
                           "layers": [{k: np.asarray(v, np.float32) for k, v in ly.items()}
                                      for ly in params["layers"]]}
        cfg = T.TrackingInfotaxisConfig()
        chosen = {k: getattr(section or BeliefValueConfig(), k)
                  for k in ("before_hit", "after_found")}
    else:
        cfg = section or T.TrackingInfotaxisConfig()
        cfg.validate()
    settings = {"ndim": int(env.ndim), "Ngrid": int(env.Ngrid),
                "space_aware": bool(cfg.space_aware), "tie_tolerance": float(cfg.tie_tolerance),
                "value": algorithm == BELIEF_VALUE}
    if algorithm == BELIEF_VALUE:  # at "value" left out, as bundles made before them
        settings.update({k: v for k, v in chosen.items() if v != "value"})
    return consts, settings


def _planner(algorithm: str, env, section) -> tuple[dict, dict, dict]:
    """``(constants, settings, more of bundle.json)``."""
    if algorithm == GRADIENT:
        return {"moves": np.asarray(env.default_params().moves, np.float32)}, {}, {}
    if algorithm in (TRACKING_INFOTAXIS, BELIEF_VALUE):
        consts, settings = tracking_constants(algorithm, env, section)
        return consts, settings, {}
    from mbmarl.algos.infotaxis import InfotaxisConfig

    consts, settings = planner_constants(env, section)
    return consts, settings, {"infotaxis_config": asdict(section or InfotaxisConfig())}


def export_planner_bundle(algorithm: str, env, spec, section, out, comm_loss: float,
                          source: dict, overwrite: bool = False) -> dict:
    """Write the bundle of the searcher ``algorithm`` (``section``: its options) in ``env``
    (``spec`` rebuilds the world, ``source`` says where it came from) to ``out``; its
    bundle.json as a dict."""
    from mbmarl.artifacts.folders import atomic_folder, check_folder_out
    from mbmarl.artifacts.treeio import flatten
    from mbmarl.deploy.bundle import policy_head, seal
    from mbmarl.deploy.policy_bundle import FORMAT, PLANNERS

    if algorithm not in PLANNERS:
        raise InputError(f"{algorithm} has no planner bundle (those: {', '.join(PLANNERS)})")
    check_folder_out(out, overwrite, kind=FORMAT)  # before any work
    consts, settings, more = _planner(algorithm, env, section)
    arrays = flatten(algorithm, consts, {})
    with atomic_folder(out, overwrite=overwrite, kind=FORMAT) as tmp:
        np.savez_compressed(tmp / "weights.npz", **arrays)
        meta = {
            **policy_head(algorithm, env, comm_loss, source),
            "env_spec": spec.to_dict(),
            "state": STATE,
            "planner": settings,
            **more,
        }
        return seal(tmp, meta)


def export_run_planner(run, out, algorithm: str, overwrite: bool = False) -> dict:
    """The searcher ``algorithm`` as a run folder configured it, in the run's world."""
    from mbmarl.algos.registry import get
    from mbmarl.deploy.bundle import provenance
    from mbmarl.envs.registry import make_env
    from mbmarl.pipeline.folder import RunFolder

    cfg, spec = RunFolder(run).read_config()
    env = make_env(spec)
    source = provenance(run, cfg.seed_list[0], spec)
    algo = get(algorithm)
    section = cfg.section(algo) if algo.config is not None else None
    return export_planner_bundle(algorithm, env, spec, section, out, float(cfg.comm.loss),
                                 source, overwrite)


def planner_from_meta(pb, env) -> tuple[dict, dict]:
    """A bundle's searcher rebuilt for another world ``env`` (infotaxis: from the options it
    records, ``infotaxis_config``), checked as a loaded bundle's constants are."""
    from mbmarl.algos.infotaxis import InfotaxisConfig
    from mbmarl.deploy.bundle_files import BundleError
    from mbmarl.deploy.policy_bundle import check_planner

    section = None
    if pb.algorithm == INFOTAXIS:
        opts = pb.meta.get("infotaxis_config")
        if not isinstance(opts, dict):
            raise InputError(f"{pb.root}: infotaxis_config must map infotaxis's options to "
                              "values")
        try:
            section = InfotaxisConfig(**{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in opts.items()})
        except TypeError as exc:
            raise InputError(f"{pb.root}: infotaxis_config is not infotaxis's ({exc})") \
                from None
    consts, settings, _ = _planner(pb.algorithm, env, section)
    try:
        return check_planner(pb.algorithm, consts, settings, f"{pb.root} in {env.field.name}")
    except BundleError as exc:
        raise InputError(str(exc)) from None
