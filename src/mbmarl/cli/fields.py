"""``mbmarl field generate | stats | plot``."""

from __future__ import annotations

import time

from mbmarl.cli.common import JSON_HELP, dataclass_args, dataclass_from_args, emit, log, table
from mbmarl.support.errors import InputError


def cmd_generate(args) -> int:
    from mbmarl.artifacts.folders import check_file_out
    from mbmarl.fields import save_field
    from mbmarl.fields.io import check_field_suffix
    from mbmarl.fields.stats import field_stats
    from mbmarl.fields.synth import PlumeConfig, check_plume_size, generate_plume

    check_file_out(args.out, args.overwrite)  # before any work: not a folder, not a file
    check_field_suffix(args.out)  # the suffix names the format written
    cfg = dataclass_from_args(PlumeConfig, args)
    cfg.validate()
    check_plume_size(cfg)
    t0 = time.perf_counter()
    log("simulating puffs ...")
    fld = generate_plume(cfg)
    log(f"generated {fld.n} points in {time.perf_counter() - t0:.1f} s")
    save_field(fld, args.out, overwrite=args.overwrite)
    stats = field_stats(fld)
    stats.pop("local_maxima_points")
    stats["out"] = str(args.out)
    emit(args, stats, lambda s: table(f"field written to {args.out}", list(s.items())))
    return 0


def _ranges(items, what: str) -> dict:
    out = {}
    for text in items or ():
        name, sep, value = text.partition("=")
        if not sep:
            raise InputError(f"{what} {text!r}: write knob=lo,hi")
        out[name.strip()] = tuple(v.strip() for v in value.split(",")) if value else ()
    return out


def cmd_family(args) -> int:
    from mbmarl.fields.family import HELDOUT_RANGES, TRAIN_RANGES, FamilySpec, save_family
    from mbmarl.support.progress import Progress

    train = {**TRAIN_RANGES, **_ranges(args.range, "--range")}
    heldout = _ranges(args.heldout_range, "--heldout-range") or dict(HELDOUT_RANGES)
    spec = FamilySpec(train=args.n, heldout=args.heldout, seed=args.seed, train_ranges=train,
                      heldout_ranges=heldout, cloud=args.cloud)
    spec.validate()
    with Progress(spec.train + spec.heldout, "field family") as bar:
        meta = save_family(spec, args.out, args.overwrite,
                           progress=lambda d, t: bar.update(d, f"{d} of {t} fields"))
    out = {"out": str(args.out), "train": spec.train, "heldout": spec.heldout,
           "train_ranges": meta["train_ranges"], "heldout_ranges": meta["heldout_ranges"],
           "cloud": spec.cloud}
    emit(args, out, lambda s: table(f"field family written to {args.out}", list(s.items())))
    return 0


def _stats_for(args):
    from mbmarl.fields import resolve_field
    from mbmarl.fields.stats import field_stats

    fld = resolve_field(args.field)
    return fld, field_stats(fld)


def cmd_stats(args) -> int:
    _, stats = _stats_for(args)
    if not args.all_maxima:
        stats.pop("local_maxima_points")
    rows = lambda s: [(k, v) for k, v in s.items() if k != "local_maxima_points"]
    emit(args, stats, lambda s: table("field statistics", rows(s)))
    return 0


def cmd_plot(args) -> int:
    import numpy as np

    from mbmarl.fields.stats import local_maxima
    from mbmarl.reporting.plots import check_figure_out, check_slices, plot_field

    check_figure_out(args.out)  # before any work
    check_slices(args.slices)
    fld, _ = _stats_for(args)
    maxima = local_maxima(fld)
    maxima = maxima[np.linalg.norm(fld.points[maxima] - fld.source, axis=1) > 2 * fld.spacing]
    plot_field(fld, args.out, maxima=maxima, n_slices=args.slices)
    log(f"wrote {args.out}")
    return 0


def add_parsers(sub) -> None:
    from mbmarl.fields.plume_config import PlumeConfig

    fld = sub.add_parser("field", help="generate, describe and plot fields")
    fsub = fld.add_subparsers(dest="field_command", required=True)
    gen = fsub.add_parser("generate", help="synthesize a plume field (puff model)")
    gen.add_argument("--out", required=True, help="output .npz")
    gen.add_argument("--overwrite", action="store_true", help="replace an existing file")
    gen.add_argument("--json", action="store_true", help=JSON_HELP)
    dataclass_args(gen, PlumeConfig, "plume knobs (defaults give the default field)")
    gen.set_defaults(func=cmd_generate)
    fam = fsub.add_parser("family", help="many plumes with drawn knobs: a train and a "
                                         "held-out split (docs/worlds.md)")
    fam.add_argument("--out", required=True, help="output folder")
    fam.add_argument("--n", type=int, default=16, help="fields in the train split (default 16)")
    fam.add_argument("--heldout", type=int, default=4,
                     help="fields in the held-out split (default 4)")
    fam.add_argument("--seed", type=int, default=0, help="the family's seed (default 0)")
    fam.add_argument("--range", action="append", metavar="KNOB=LO,HI",
                     help="a train range, e.g. current=0.05,0.2 (knobs: source_x, source_y, "
                          "current, current_heading, n_eddies, diffusivity, release_interval)")
    fam.add_argument("--heldout-range", action="append", metavar="KNOB=LO,HI",
                     help="a knob the held-out split draws outside its train range (given "
                          "once or more, these replace the defaults: source_x=0.35,0.5, "
                          "source_y=0.75,0.9, current_heading=0.35,0.6, n_eddies=8,10)")
    fam.add_argument("--cloud", type=float, default=0.0,
                     help="resample each field as an irregular cloud keeping this fraction of "
                          "its points (default 0: the grid)")
    fam.add_argument("--overwrite", action="store_true", help="replace a family folder")
    fam.add_argument("--json", action="store_true", help=JSON_HELP)
    fam.set_defaults(func=cmd_family)
    st = fsub.add_parser("stats", help="field statistics")
    st.add_argument("--field", help="field file (default: the built-in plume)")
    st.add_argument("--all-maxima", action="store_true", help="list the local maxima too")
    st.add_argument("--json", action="store_true", help=JSON_HELP)
    st.set_defaults(func=cmd_stats)
    pl = fsub.add_parser("plot", help="horizontal slices with source and local maxima")
    pl.add_argument("--field", help="field file (default: the built-in plume)")
    pl.add_argument("--out", required=True, help="figure to write (.png, .pdf, .svg)")
    pl.add_argument("--slices", type=int, default=4, help="depth slices drawn, 1..32 (default 4)")
    pl.set_defaults(func=cmd_plot)
