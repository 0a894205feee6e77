"""``mbmarl reproduce``: plan the cells, run those not yet done (here or on Ray), report.

OUT/reproduce.json   the project version and scale this folder was made with
OUT/cells/<key>.json one finished cell (written atomically the moment it finishes)
OUT/cache/           data sets and behavior sets shared between cells (not results)
OUT/results.json     experiments and claims; OUT/report.md, OUT/figures/*.png

Rerunning the same command skips finished cells, so a killed run loses only the cells in
flight, and the report of a resumed run is the uninterrupted run's.
"""

from __future__ import annotations

import time
from pathlib import Path

from mbmarl import __version__
from mbmarl.artifacts.folders import (
    check_writable,
    name_lock,
    read_json_dict,
    safe_name,
    write_json,
)
from mbmarl.reproduce.cells import Cell, result_damage, run_cell
from mbmarl.reproduce.scales import SCALES
from mbmarl.reproduce.studies import STUDIES
from mbmarl.support.errors import InputError

FORMAT = "mbmarl.reproduce"
CELL = "mbmarl.reproduce.cell"


def check_request(scale: str, only, out: Path, seeds, study: str = "paper",
                  first_seed=None, budgets=None, report_only: bool = False) -> None:
    if scale not in SCALES:
        raise InputError(f"unknown scale {scale!r} (choose from {', '.join(SCALES)})")
    if study not in STUDIES:
        raise InputError(f"unknown study {study!r} (choose from {', '.join(STUDIES)})")
    st = STUDIES[study]
    table = st.experiments
    if only is not None and not list(only):
        raise InputError(f"--only names no experiment (give comma-separated ids from "
                          f"{', '.join(table)})")
    unknown = [e for e in only or [] if e not in table]
    if unknown:
        raise InputError(f"unknown experiment id(s) {unknown} (choose from "
                          f"{', '.join(table)})")
    if seeds is not None and seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {seeds}")
    if first_seed is not None and not 0 <= first_seed < 2**30:
        raise InputError(f"--first-seed must be between 0 and 2**30, got {first_seed}")
    partial = [n for n, s in STUDIES.items() if s.partial_report]
    if budgets is not None and not st.takes_budgets:
        raise InputError(f"--budgets is for --study "
                          f"{', '.join(n for n, s in STUDIES.items() if s.takes_budgets)}")
    if report_only and not st.partial_report:  # only such a report pairs cells by seed
        raise InputError(f"--report-only is for --study {', '.join(partial)} (the other "
                          "reports need every cell)")
    if report_only and not (out / "reproduce.json").is_file():
        raise InputError(f"{out}: no reproduction folder to report on")
    check_writable(out)
    manifest = out / "reproduce.json"
    if manifest.is_file():
        m = read_json_dict(manifest, FORMAT, "reproduction folder")
        made = (m.get("version"), m.get("scale"), m.get("study", "paper"))
        if made != (__version__, scale, study):
            raise InputError(f"{out}: holds cells of mbmarl {made[0]} at scale {made[1]!r} "
                              f"(study {made[2]}), not {__version__} at {scale!r} (study "
                              f"{study}); choose another --out")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: exists and is not a reproduction folder")


def connect_ray(address):
    try:
        import ray
    except ImportError:
        raise InputError("--backend ray needs Ray (pip install 'mbmarl[ray]')") from None
    if address and address != "auto":
        _check_reachable(address)
    try:
        if address:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False)
        else:
            ray.init(logging_level="ERROR", log_to_driver=False, include_dashboard=False)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError...
        raise InputError(f"--address {address}: cannot reach a Ray cluster "
                          f"({exc.__class__.__name__})") from None
    return ray


def _check_reachable(address: str) -> None:
    """Ray retries an unreachable head for a long while: look first (5 s)."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
    except (OSError, ValueError):
        raise InputError(f"--address {address}: cannot reach a Ray cluster there") from None


def _quiet(msg):
    pass


def reproduce(scale: str = "smoke", only=None, seeds=None, out=None,
              backend: str = "local", address=None, log=print, study: str = "paper",
              first_seed=None, budgets=None, report_only: bool = False) -> dict:
    """Run the study's missing cells, then write its report; with ``report_only`` (the budget
    study) run nothing and report on the cells finished so far, naming the missing ones."""
    st = STUDIES.get(study)
    default = st.default_out.format(study=study, scale=scale) if st else "results/unknown"
    out = Path(out if out is not None else default)
    check_request(scale, only, out, seeds, study, first_seed, budgets, report_only)
    if backend not in ("local", "ray"):
        raise InputError(f"unknown backend {backend!r} (local or ray)")
    sc = SCALES[scale]
    experiments = st.plan(sc, only, seeds, first_seed, budgets)
    cells = {c.key: c for conds in experiments.values() for cs in conds.values() for c in cs}
    for k in cells:  # a key names a file under cells/: one plain path component
        safe_name(k, "reproduction cell key")
    done_dir = out / "cells"
    ray = connect_ray(address) if backend == "ray" else None
    out.parent.mkdir(parents=True, exist_ok=True)
    with name_lock(out.parent, out.name):
        write_json(out / "reproduce.json", {"format": FORMAT, "version": __version__,
                                            "scale": scale, "study": study}, indent=1)
        results = {}
        for k, c in cells.items():
            got = finished_result(done_dir / f"{k}.json", c, log, report_only)
            if got is not None:
                results[k] = got
        todo = [c for k, c in cells.items() if k not in results]
        if report_only:
            return _report_done(st, experiments, results, todo, sc, out, log)
        est = sum(cell_estimate(sc, c) for c in todo)
        log(f"reproduce ({scale}): {len(cells)} cells, {len(cells) - len(todo)} done, "
            f"{len(todo)} to run (about {est / 60:.0f} min on a 2-core CPU)")
        t0 = time.perf_counter()

        def finished(i, cell, result):
            write_json(done_dir / f"{cell.key}.json", {"format": CELL, "cell": cell.to_dict(),
                                                        "result": result}, indent=1)
            results[cell.key] = result
            elapsed = time.perf_counter() - t0
            eta = elapsed / i * (len(todo) - i)
            log(f"cells {len(cells) - len(todo) + i}/{len(cells)} ({elapsed:.0f} s, about "
                f"{eta:.0f} s left)")

        if ray is None:
            for i, cell in enumerate(todo, 1):
                finished(i, cell, run_cell(cell, out / "cache", _quiet))
        else:
            _run_on_ray(ray, todo, out, finished)
        missing = [k for k in cells if k not in results]
        if missing:
            raise InputError(f"{out}: cells {missing[:3]} gave no result")
    return st.write_report(experiments, results, sc, out)


def _report_done(st, experiments, results, todo, sc, out, log) -> dict:
    done = {e: {k: [c for c in cs if c.key in results] for k, cs in conds.items()}
            for e, conds in experiments.items()}
    done = {e: {k: cs for k, cs in conds.items() if cs} for e, conds in done.items()}
    done = {e: conds for e, conds in done.items() if conds}
    if not done:
        raise InputError(f"{out}: no finished cell to report on")
    log(f"report on {len(results)} finished cells; {len(todo)} missing (not run yet or damaged)")
    missing = [f"{c.seed}: {c.config.get('online_episodes')} online, "
               f"{c.config.get('collect', {}).get('episodes')} collection episodes"
               for c in todo]
    return st.write_report(done, results, sc, out, missing=missing)


def cell_estimate(sc, cell: Cell) -> float:
    """Rough seconds for one cell: the scale's figure, half of it fixed and half growing with
    the cell's online and collection episodes (the budget study's cells run up to 33 times the
    scale's)."""
    from mbmarl.pipeline.run_config import RunConfig
    from mbmarl.settings.config_files import default

    # what a cell runs where neither the scale nor the cell names it: the run config's defaults
    base_on = sc.base.get("online_episodes", default(RunConfig, "online_episodes"))
    base_col = sc.base.get("collect", {}).get("episodes", default(RunConfig, "collect.episodes"))
    on = cell.config.get("online_episodes", base_on) / base_on
    col = cell.config.get("collect", {}).get("episodes", base_col) / base_col
    return sc.est_cell_s * (0.5 + 0.5 * max(on, col, 1.0))


def finished_result(path: Path, cell: Cell, log, report_only: bool = False) -> dict | None:
    """The result of a finished cell's file, or ``None`` where there is none yet or it is
    damaged (malformed, truncated, without a result, of another cell, of wrong types): a
    damaged cell is rerun (one log line says so) and its file replaced when it finishes; with
    ``report_only`` it is left out of the report instead."""
    if not path.exists() and not path.is_symlink():
        return None
    if not path.is_file():
        raise InputError(f"{path}: a cell's result must be a file; move this away")
    try:
        doc = read_json_dict(path, CELL, "reproduction cell")
        why = cell_damage(doc, cell)
    except InputError as exc:
        why = str(exc).removeprefix(f"{path}: ").removeprefix(f"{path.parent}: ")
    if why is None:
        return doc["result"]
    log(f"{path}: damaged ({why}): " + ("left out of the report (a run without "
                                         "--report-only reruns it)" if report_only
                                         else "rerunning the cell"))
    return None


def _is_num(x) -> bool:
    return x is None or isinstance(x, int | float)  # None: a NaN, as strict JSON writes it


def _numbers(x, depth: int = 1) -> bool:
    if depth == 0:
        return _is_num(x)
    return isinstance(x, list) and all(_numbers(v, depth - 1) for v in x)


def cell_damage(doc: dict, cell: Cell) -> str | None:
    """What is wrong with a cell file's ``doc`` (``None``: nothing): the structure
    :func:`mbmarl.reproduce.cells.run_cell` writes and the reports read."""
    if doc.get("cell") not in cell.written_as():
        return "made for another cell"
    r = doc.get("result")
    if not isinstance(r, dict):
        return "no result"
    if not isinstance(r.get("summary"), dict) or not isinstance(r.get("algorithms"), dict):
        return "result without summary or algorithms"
    wanted = cell.config.get("algorithms")
    if wanted is not None and set(r["algorithms"]) != set(wanted):
        return f"results of algorithms {sorted(r['algorithms'])[:6]}, not {sorted(wanted)}"
    for name, a in r["algorithms"].items():
        if not isinstance(a, dict) or not _numbers(a.get("curve")) or not _numbers(
            a.get("success_curve")
        ):
            return f"algorithm {name!r} without its curves"
        scalars = ("final_avg_reward", "success_rate", "agent_success_rate", "mean_steps")
        if not all(_is_num(a.get(k)) for k in scalars):
            return f"algorithm {name!r} with a result that is not a number"
        if a.get("explore") is not None and not isinstance(a["explore"], dict):
            return f"algorithm {name!r} with a malformed explore evaluation"
    checks = {"collection_curve": lambda v: _numbers(v),
              "action_distribution": lambda v: _numbers(v, 2),
              "behaviors": lambda v: isinstance(v, dict),
              "embedded": lambda v: isinstance(v, dict)}
    for k, ok in checks.items():
        if k in r and not ok(r[k]):
            return f"malformed {k}"
    if cell.kind == "embedded" and "embedded" not in r:
        return "no embedded test"
    return result_damage(r)


def _run_on_ray(ray, todo, out, finished):
    cache = str((out / "cache").resolve())
    task = ray.remote(lambda d, c: run_cell(Cell.from_dict(d), c, _quiet))
    pending = {task.remote(cell.to_dict(), cache): cell for cell in todo}
    i = 0
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            cell = pending.pop(ready[0])
            i += 1
            finished(i, cell, ray.get(ready[0]))
    finally:
        ray.shutdown()
