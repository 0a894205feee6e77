"""Inferred-plume infotaxis as a policy bundle (``algorithm: infotaxis``): the constants its
numpy runtime (:mod:`mbmarl.deploy.infotaxis_runtime`) needs to fly where the compiled
searcher flies, taken from the model the compiled searcher builds (one source of them).

``weights.npz`` holds ``infotaxis/...``: the plume model on the belief's cells
(:class:`mbmarl.algos.plume_belief.Plume`'s fields), the field's points, the moves and the
lookup table that snaps a position to a point, and the moves from every point to every cell
(space-aware with ``distance = moves``). ``bundle.json``'s ``planner`` holds the settings
(hypotheses planned on, bins, the release integrated out or not, the objective). It learns
nothing: the bundle is the world's map, the robot's moves and the searcher's options."""

from __future__ import annotations

import numpy as np

from mbmarl.support.errors import MbmarlError

FORMAT_NOTE = ("each agent's own observation (position in the box's frame, reading in the "
               "sensor's units); it fuses the states the others send")


def planner_constants(env, section) -> tuple[dict, dict]:
    """``(constants, settings)`` of the searcher ``section`` configures in ``env``."""
    from mbmarl.algos.infotaxis import InfotaxisConfig, build_model

    cfg = section or InfotaxisConfig()
    m = build_model(env, cfg)
    if m.cast != "infotaxis":
        raise MbmarlError(f"infotaxis: before_detection = {m.cast} has no robot runtime yet "
                          "(export the default, before_detection = infotaxis)")
    p = m.env_params
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    consts = {k: f32(v) for k, v in m.plume._asdict().items()}
    consts |= {"points": f32(p.points), "moves": f32(p.moves), "step_size": f32(p.step_size),
               "upper": f32(p.upper), "detect2": f32(p.detection_range) ** 2,
               "lut_shape": f32(p.lut_shape), "cell": f32(p.cell), "table": f32(p.table)}
    if m.reach is not None:
        consts["reach"] = f32(m.reach)
    consts = {k: np.asarray(v, np.float32) for k, v in consts.items()}  # 0-d arrays, as loaded
    settings = {"plan": int(m.plan), "bins": int(m.bins), "marginal": bool(m.marginal),
                "space_aware": bool(cfg.space_aware), "aware_offset": float(m.aware_offset),
                "stay": bool(m.stay)}
    return consts, settings


def export_infotaxis_bundle(env, spec, section, out, comm_loss: float, source: dict,
                            overwrite: bool = False) -> dict:
    """Write the bundle of ``section``'s searcher in ``env`` (``spec`` rebuilds the world,
    ``source`` says where it came from) to ``out``; its bundle.json as a dict."""
    from mbmarl.algos.infotaxis import InfotaxisConfig
    from mbmarl.artifacts.folders import atomic_folder, check_folder_out
    from mbmarl.artifacts.treeio import flatten
    from mbmarl.deploy.bundle import seal
    from mbmarl.deploy.policy_bundle import FORMAT, VERSION
    from mbmarl.support.names import INFOTAXIS

    check_folder_out(out, overwrite, kind=FORMAT)  # before any work
    consts, settings = planner_constants(env, section)
    arrays = flatten("infotaxis", consts, {})
    from dataclasses import asdict

    with atomic_folder(out, overwrite=overwrite, kind=FORMAT) as tmp:
        np.savez_compressed(tmp / "weights.npz", **arrays)
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "algorithm": INFOTAXIS,
            **source,
            "env_spec": spec.to_dict(),
            "num_agents": int(env.num_agents),
            "obs_dim": int(env.obs_dim),
            "num_actions": int(env.num_actions),
            "trained_comm_loss": float(comm_loss),
            "state": FORMAT_NOTE,
            "planner": settings,
            "infotaxis_config": asdict(section or InfotaxisConfig()),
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
    return export_infotaxis_bundle(env, spec, cfg.section(get(algorithm)), out,
                                   float(cfg.comm.loss), source, overwrite)


def planner_from_meta(pb, env) -> tuple[dict, dict]:
    """A bundle's searcher rebuilt for another world ``env`` from the options it records
    (``infotaxis_config``), checked as a loaded bundle's constants are."""
    from mbmarl.algos.infotaxis import InfotaxisConfig
    from mbmarl.deploy.bundle_files import BundleError
    from mbmarl.deploy.infotaxis_runtime import check_constants

    opts = pb.meta.get("infotaxis_config")
    if not isinstance(opts, dict):
        raise MbmarlError(f"{pb.root}: infotaxis_config must map infotaxis's options to values")
    try:
        cfg = InfotaxisConfig(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in opts.items()})
    except TypeError as exc:
        raise MbmarlError(f"{pb.root}: infotaxis_config is not infotaxis's ({exc})") from None
    consts, settings = planner_constants(env, cfg)
    try:
        return check_constants(consts, settings, f"{pb.root} in {env.field.name}")
    except BundleError as exc:
        raise MbmarlError(str(exc)) from None
