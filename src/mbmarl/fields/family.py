"""A field family: many plumes from the generator, a train split and a held-out split.

One searcher for plumes it has never seen must be trained on many and judged on others. A
family draws each field's knobs (release position, current speed and heading, eddies,
diffusivity, release interval) uniformly from ranges; the held-out split draws the knobs it
names from ranges that do not overlap the train split's (headings or eddy counts no training
field had), so "unseen" is a fact of the metadata, not a hope. Optionally every field is
resampled as an irregular point cloud (a survey's points, not a grid).

``DIR/family.json`` records the ranges, the fixed knobs and, per field, its split, file, knobs,
release and digest; ``DIR/train/field_000.npz ...`` and ``DIR/heldout/...`` hold the fields.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from mbmarl.fields.field import Field
from mbmarl.fields.synth import PlumeConfig, check_plume_size, generate_plume
from mbmarl.support.errors import InputError

FORMAT, VERSION = "mbmarl.field_family", 1
SPLITS = ("train", "heldout")

# knob: (what it sets, whole numbers only); source_x / source_y are fractions of the box
KNOBS = {
    "source_x": ("release x as a fraction of the box", False),
    "source_y": ("release y as a fraction of the box", False),
    "current": ("surface current speed [m/s]", False),
    "current_heading": ("current heading [rad], 0 = +x", False),
    "n_eddies": ("number of eddies", True),
    "diffusivity": ("puff growth diffusivity [m^2/s]", False),
    "release_interval": ("seconds between puffs", False),
}

# ours: around the default field's knobs (release at x 0.16, y 0.5; current 0.12 at heading 0;
# 6 eddies; K 0.01; a puff every 2 s), wide enough to move the plume's path and its traps
TRAIN_RANGES = {
    "source_x": (0.1, 0.3), "source_y": (0.3, 0.7), "current": (0.08, 0.16),
    "current_heading": (-0.3, 0.3), "n_eddies": (3, 7), "diffusivity": (0.005, 0.02),
    "release_interval": (1.5, 3.0),
}
# the held-out split's knobs outside the train ranges: the release elsewhere (a policy trained
# over a family learns where its sources lie: with the release drawn from the train ranges, a
# held-out split measured that prior, not the search), a turned current, more eddies
HELDOUT_RANGES = {"source_x": (0.35, 0.5), "source_y": (0.75, 0.9),
                  "current_heading": (0.35, 0.6), "n_eddies": (8, 10)}


@dataclass(frozen=True)
class FamilySpec:
    train: int = 16  # fields in the train split
    heldout: int = 4  # fields in the held-out split
    seed: int = 0
    train_ranges: dict = field(default_factory=lambda: dict(TRAIN_RANGES))
    heldout_ranges: dict = field(default_factory=lambda: dict(HELDOUT_RANGES))
    base: PlumeConfig = field(default_factory=PlumeConfig)  # every knob not drawn
    cloud: float = 0.0  # > 0: keep this fraction of the points, jittered (a survey's cloud)

    def validate(self) -> None:
        for name, count in (("train", self.train), ("heldout", self.heldout)):
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise InputError(f"a family needs at least one {name} field, got {count!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed must be a whole number >= 0, got {self.seed!r}")
        if not (self.cloud == 0 or 0 < self.cloud <= 1):  # NaN fails both
            raise InputError(f"cloud must be 0 (the grid) or a fraction in (0, 1], got "
                              f"{self.cloud}")
        missing = sorted(set(KNOBS) - set(self.train_ranges))
        if missing:
            raise InputError(f"train ranges lack {', '.join(missing)}")
        for attr, split in (("train_ranges", "train"), ("heldout_ranges", "held-out")):
            given = getattr(self, attr)
            if not isinstance(given, dict):
                raise InputError(f"{split} ranges must map knobs to lo,hi pairs")
            # numbers from here on (a range may come as text from the command line)
            object.__setattr__(self, attr, {k: check_range(k, v, split) for k, v in given.items()})
        if not self.heldout_ranges:
            raise InputError("the held-out split names no knob outside the train ranges, so "
                              "its fields would not be unseen")
        for name, (lo, hi) in self.heldout_ranges.items():
            tlo, thi = self.train_ranges[name]
            if lo <= thi and tlo <= hi:
                raise InputError(f"held-out {name} [{lo:g}, {hi:g}] overlaps the train range "
                                  f"[{tlo:g}, {thi:g}]")
        self.base.validate()
        check_plume_size(self.base)

    def ranges(self, split: str) -> dict:
        return self.train_ranges if split == "train" else {**self.train_ranges,
                                                           **self.heldout_ranges}

    def count(self, split: str) -> int:
        return self.train if split == "train" else self.heldout


def check_range(name: str, rng, split: str = "train") -> tuple[float, float]:
    if name not in KNOBS:
        raise InputError(f"unknown knob {name!r} (choose from {', '.join(KNOBS)})")
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError, RecursionError):
        raise InputError(f"{split} {name}: a range is two numbers lo,hi, got {rng!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{split} {name}: range [{lo}, {hi}] is not finite")
    if lo > hi:
        raise InputError(f"{split} {name}: range [{lo:g}, {hi:g}] is inverted")
    if KNOBS[name][1] and math.floor(hi) < math.ceil(lo):
        raise InputError(f"{split} {name}: range [{lo:g}, {hi:g}] holds no whole number")
    if name in ("source_x", "source_y") and not (0 <= lo and hi <= 1):
        raise InputError(f"{split} {name}: a fraction of the box, in [0, 1], got "
                          f"[{lo:g}, {hi:g}]")
    return lo, hi


def draw_knobs(ranges: dict, rng: np.random.Generator) -> dict:
    out = {}
    for name in KNOBS:  # a fixed order, so a seed gives the same knobs
        lo, hi = ranges[name]
        if KNOBS[name][1]:
            out[name] = int(rng.integers(math.ceil(lo), math.floor(hi) + 1))
        else:
            out[name] = float(rng.uniform(lo, hi))
    return out


def plume_config(base: PlumeConfig, knobs: dict, seed: int) -> PlumeConfig:
    ex, ey, _ = base.extent
    source = (knobs["source_x"] * ex, knobs["source_y"] * ey, base.source[2])
    rest = {k: v for k, v in knobs.items() if k not in ("source_x", "source_y")}
    return replace(base, seed=seed, source=source, **rest)


def as_cloud(fld: Field, keep: float, rng: np.random.Generator) -> Field:
    """A survey's view of a gridded field: a random ``keep`` fraction of its points, each moved
    by up to a third of the spacing, with the reading of the point it came from; the highest
    reading is always kept, so the target stays where the plume has it."""
    n = fld.n
    chosen = rng.random(n) < keep
    chosen[fld.source_index] = True
    jitter = rng.uniform(-1, 1, (n, 3)) * (fld.spacing / 3.0)
    flat = np.ptp(fld.points, axis=0) == 0
    jitter[:, flat] = 0.0
    points = np.clip(fld.points + jitter, fld.lower, fld.upper)[chosen]
    meta = {**fld.meta, "cloud": {"keep": keep}}
    return Field.from_arrays(points, fld.conc[chosen], name=f"{fld.name}-cloud", meta=meta)


def field_seed(spec: FamilySpec, split: str, i: int) -> int:
    return int(np.random.SeedSequence([spec.seed, SPLITS.index(split), i]).generate_state(1)[0]
               & 0x7FFFFFFF)


def iter_family(spec: FamilySpec, progress=None):
    """Each field as it is drawn, ``(Field, record)`` (the record names its split and index);
    deterministic for ``spec``, one field in memory at a time."""
    spec.validate()
    total, done = spec.train + spec.heldout, 0
    for split in SPLITS:
        for i in range(spec.count(split)):
            seed = field_seed(spec, split, i)
            rng = np.random.default_rng(seed)
            knobs = draw_knobs(spec.ranges(split), rng)
            cfg = plume_config(spec.base, knobs, seed)
            fld = generate_plume(cfg)
            if spec.cloud:
                fld = as_cloud(fld, spec.cloud, rng)
            done += 1
            if progress:
                progress(done, total)
            yield fld, {"split": split, "index": i, "file": f"{split}/field_{i:03d}.npz",
                        "seed": seed, "knobs": knobs, "release": list(cfg.source),
                        "points": fld.n, "digest": fld.digest}


def draw_family(spec: FamilySpec, progress=None):
    """``(fields {split: [Field]}, records [dict])``; deterministic for ``spec``."""
    fields, records = {s: [] for s in SPLITS}, []
    for fld, record in iter_family(spec, progress):
        fields[record["split"]].append(fld)
        records.append(record)
    return fields, records


def save_family(spec: FamilySpec, out, overwrite: bool = False, progress=None) -> dict:
    """Draw the family and write it atomically to ``out``, each field as it is drawn; refused
    after the first field when the whole would not fit on the disk. Returns its metadata."""
    from mbmarl.artifacts.folders import atomic_folder, check_folder_out, write_json
    from mbmarl.fields.io import save_field
    from mbmarl.settings.limits import check_disk

    spec.validate()
    check_folder_out(out, overwrite, FORMAT)  # before the minutes of drawing
    records, total = [], spec.train + spec.heldout
    with atomic_folder(out, overwrite, kind=FORMAT) as tmp:
        for split in SPLITS:
            (tmp / split).mkdir()
        for fld, record in iter_family(spec, progress):
            path = tmp / record["file"]
            save_field(fld, path, overwrite=False)
            if not records:  # fields of one family are about one size: this one's times all
                check_disk(1.1 * path.stat().st_size * (total - 1), tmp,
                           f"a family of {total} fields")
            records.append(record)
        meta = {"format": FORMAT, "version": VERSION, "seed": spec.seed,
                "train_ranges": {k: list(v) for k, v in spec.train_ranges.items()},
                "heldout_ranges": {k: list(v) for k, v in spec.heldout_ranges.items()},
                "base": asdict(spec.base), "cloud": spec.cloud, "fields": records}
        write_json(tmp / "family.json", meta)
    return meta


def load_family(path, split: str | None = None) -> tuple[dict, list[Field]]:
    """``(metadata, fields)`` of one split (or all), each field checked against its digest."""
    from mbmarl.artifacts.folders import inside, read_json_dict
    from mbmarl.fields.io import load_field

    path = Path(path)
    if split is not None and split not in SPLITS:
        raise InputError(f"unknown split {split!r} (choose from {', '.join(SPLITS)})")
    meta = read_json_dict(path / "family.json", FORMAT, "field family")
    records = meta.get("fields")
    if not isinstance(records, list) or not records:
        raise InputError(f"{path}: the family holds no field")
    out = []
    for r in records:
        if not isinstance(r, dict) or r.get("split") not in SPLITS:
            raise InputError(f"{path}/family.json: a field record is malformed")
        if split is not None and r["split"] != split:
            continue
        fld = load_field(inside(path, str(r.get("file"))))
        if fld.digest != r.get("digest"):
            raise InputError(f"{path}/{r['file']}: does not match its digest in family.json")
        out.append(fld)
    if not out:
        raise InputError(f"{path}: no field in the {split} split")
    return meta, out
