"""What infotaxis knows: its settings (:class:`InfotaxisConfig`) and the plume hypotheses it
holds (:func:`physics`), checked before anything is built.

**What the searcher knows** (``model``): ``inferred`` (the default) knows only the prior box
of every knob (``prior_*``, broad by default; a user narrows one, or gives a knob's value
with ``current``/``heading``/``diffusivity``/``threshold``, which fixes it). ``known`` is the
**oracle**: one hypothesis, the field generator's true knobs (current, heading, diffusivity,
threshold), which no user of a real plume has; it exists for comparison only and is reported
as the oracle. A field without knobs (a user's CSV) gives the oracle nothing to read: it uses
the knobs the user gave, else the defaults below, and says so. ``fitted`` is the other oracle:
the one hypothesis that best explains the whole field (:mod:`mbmarl.algos.plume_fit`).
``amplitude``: ``marginal`` (the default) integrates the release out, readings in the sensor's
units (:mod:`mbmarl.algos.plume_marginal`); ``prior`` draws release and threshold relative to
the field's maximum (the searcher before issue 34).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from dataclasses import fields as dc_fields
from functools import lru_cache

import numpy as np

from mbmarl.algos import plume_belief as pb
from mbmarl.algos import registry
from mbmarl.support.errors import InputError, require

DEFAULT_KNOBS = {"current": 0.1, "heading": 0.0, "diffusivity": 1.0, "threshold": 1e-3}
MODELS = ("inferred", "known", "fitted")
AMPLITUDES = ("marginal", "prior")
DISTANCES = ("moves", "manhattan")
BEFORE_DETECTION = ("infotaxis", "cast", "idle-cast")
ON_MISFIT = (registry.INFOTAXIS, registry.GRADIENT)

@dataclass(frozen=True)
class InfotaxisConfig:
    model: str = "inferred"  # oracles: "known" (the generator's knobs), "fitted" (the field's)
    # "marginal": the release integrated out, readings in any unit (plume_marginal); "prior":
    # release and threshold drawn from prior_release / prior_threshold, relative to the
    # field's maximum (the searcher before issue 34, kept for comparison)
    amplitude: str = "marginal"
    hypotheses: int = 125  # K plume hypotheses of the inferred model
    plan_hypotheses: int = 8  # M: a move is planned on the M most probable (0: all K)
    prior_current: tuple[float, float] = (0.0, 0.3)  # m/s
    prior_heading: tuple[float, float] = (-math.pi, math.pi)  # radians, 0 = +x
    prior_diffusivity: tuple[float, float] = (0.01, 3.0)  # m^2/s
    prior_release: tuple[float, float] = (0.3, 3.0)  # relative to the field's maximum
    prior_threshold: tuple[float, float] = (1e-4, 1e-2)  # relative to the field's maximum
    prior_contrast: tuple[float, float] = (1e-5, 0.1)  # marginal: threshold / release
    outlier: float = 0.05  # weight of the readings no hypothesis need explain
    belief_spacing: float | None = None  # metres; default: belief_coarsening x field spacing
    belief_coarsening: float = 3.0  # belief cell in field spacings, where no belief_spacing
    sigma: float = 1.0  # spread of log concentration around the model
    bins: int = 4  # outcome bins of a reading above the threshold, for planning
    space_aware: bool = True
    aware_offset: float = -0.5  # the constant of the space-aware objective
    distance: str = "moves"  # space-aware D: moves on the field's landing graph, or manhattan
    current: float | None = None  # a knob the user knows (fixes it); None: inferred
    heading: float | None = None
    diffusivity: float | None = None
    threshold: float | None = None
    # ours (issue 34): what an agent does until it holds a detection (its own or a teammate's
    # reading above 0). "infotaxis": the infotactic move, which on a near-flat belief walks the
    # team to the box's centre and keeps it there when the plume is elsewhere; "cast": cast as
    # gradient ascent does (straight on in a random direction, a new one when a wall blocks
    # it); "idle-cast": the infotactic move unless it lands where the agent has a reading
    # already (it would learn nothing new there), then the cast's move
    before_detection: str = "infotaxis"
    # ours (issue 34, mbmarl.algos.misfit): where the model explains an agent's readings badly
    # (its model fit below misfit_below nats per reading, over at least misfit_after readings):
    # "infotaxis" plans on it all the same; "gradient" takes gradient ascent's move instead
    on_misfit: str = registry.INFOTAXIS
    misfit_below: float = 0.0
    misfit_after: int = 20

    def validate(self):
        def ok(v, cond):
            return v is None or (math.isfinite(v) and cond(v))

        for name, allowed in (("model", MODELS), ("distance", DISTANCES),
                              ("amplitude", AMPLITUDES),
                              ("before_detection", BEFORE_DETECTION),
                              ("on_misfit", ON_MISFIT)):
            if getattr(self, name) not in allowed:
                raise InputError(f"{registry.INFOTAXIS}: {name} must be one of "
                                  f"{', '.join(allowed)}, got {getattr(self, name)!r}")
        require({
            "belief_spacing": ok(self.belief_spacing, lambda v: v > 0),
            "belief_coarsening": ok(self.belief_coarsening, lambda v: v > 0),
            "sigma": math.isfinite(self.sigma) and self.sigma > 0,
            "bins": self.bins >= 1,
            "plan_hypotheses": self.plan_hypotheses >= 0,
            "outlier": math.isfinite(self.outlier) and 0 <= self.outlier < 1,
            "aware_offset": math.isfinite(self.aware_offset) and self.aware_offset >= -0.5,
            "current": ok(self.current, lambda v: v >= 0),
            "heading": ok(self.heading, lambda v: True),
            "diffusivity": ok(self.diffusivity, lambda v: v > 0),
            # marginal: the sensor's threshold in its own units; prior: below the maximum
            "threshold": ok(self.threshold, lambda v: v > 0 and (self.marginal() or v < 1)),
            "misfit_below": math.isfinite(self.misfit_below),
            "misfit_after": self.misfit_after >= 1,
        }, registry.INFOTAXIS, obj=self)
        if self.on_misfit != ON_MISFIT[0] and not self.marginal():
            raise InputError(f"{registry.INFOTAXIS}: on_misfit = {self.on_misfit} reads the "
                              "model fit, which only the marginal model has (amplitude = "
                              "marginal)")
        if self.model == "fitted" and not self.marginal():
            raise InputError(f"{registry.INFOTAXIS}: model = fitted fits the marginal model "
                              "(amplitude = marginal)")
        if self.marginal():
            moved = [k for k in ("release", "threshold") if tuple(getattr(self, f"prior_{k}"))
                     != tuple(_FIELDS[f"prior_{k}"].default)]
            if moved:
                raise InputError(
                    f"{registry.INFOTAXIS}: prior_{moved[0]} is relative to the field's maximum "
                    "and used only with amplitude = prior; the default searcher infers the "
                    "release in the sensor's units (give a known threshold as threshold = V, "
                    "in those units)")
            pb.check_prior({"threshold": self.prior_contrast}, self.hypotheses,
                           registry.INFOTAXIS, {"threshold": "prior_contrast"})
        pb.check_prior({k: getattr(self, f"prior_{k}") for k in pb.KNOBS}, self.hypotheses,
                       registry.INFOTAXIS)

    def marginal(self) -> bool:
        """The release integrated out (the hypotheses carry threshold / release)."""
        return self.amplitude == "marginal"

    def given(self) -> dict:
        return {k: getattr(self, k) for k in DEFAULT_KNOBS if getattr(self, k) is not None}

    def prior(self) -> dict[str, tuple[float, float]]:
        """The box the hypotheses are drawn from, each knob the user gave fixed at its value.
        With the release marginalized the release is 1 and the threshold slot holds
        threshold / release (``prior_contrast``); a threshold the user gives (in the sensor's
        units) then sets each hypothesis's release instead (:func:`physics`)."""
        box = {k: tuple(float(v) for v in getattr(self, f"prior_{k}")) for k in pb.KNOBS}
        given = self.given()
        if self.marginal():
            box |= {"release": (1.0, 1.0),
                    "threshold": tuple(float(v) for v in self.prior_contrast)}
            given.pop("threshold", None)
        return box | {k: (float(v), float(v)) for k, v in given.items()}

    def count(self) -> int:
        return 1 if self.model == "known" else int(self.hypotheses)


_FIELDS = {f.name: f for f in dc_fields(InfotaxisConfig)}


# what the oracle reads from a generated field's metadata: knob -> (the keys, how to combine)
_PUFF_KNOBS = {
    "current": (("current", "shear_bottom"), lambda c, s: c * (1 + s) / 2),
    "heading": (("current_heading",), float),
    "diffusivity": (("diffusivity", "turbulence"), lambda d, t: d + t),
    "threshold": (("threshold",), float),
}


def field_knobs(fld, given=()) -> tuple[dict, bool]:
    """``(knobs, from_field)``: the generator's physics of ``fld``, for the oracle only, but
    the knobs ``given`` (the user's, which replace the field's). A field that names its
    generator but lacks a knob, or holds one no search can use, is refused in one line (the
    loader checked the types; a stranger's NPZ may claim anything)."""
    meta = fld.meta or {}
    gen = meta.get("generator")
    if gen == "puff-plume":
        cfg = meta.get("config")
        cfg = cfg if isinstance(cfg, dict) else {}
        wanted = {k: v for k, v in _PUFF_KNOBS.items() if k not in given}
        for keys, _ in wanted.values():
            _need(fld, cfg, keys, "config.")
        knobs = {k: float(combine(*(cfg[n] for n in keys))) for k, (keys, combine) in
                 wanted.items()}
        return _checked(fld, knobs), True
    if gen == "steady-advection-diffusion":
        _need(fld, meta, [k for k in ("current", "diffusivity") if k not in given], "")
        knobs = {"current": meta.get("current"), "heading": 0.0,
                 "diffusivity": meta.get("diffusivity"), "threshold": DEFAULT_KNOBS["threshold"]}
        return _checked(fld, {k: v for k, v in knobs.items() if k not in given}), True
    return dict(DEFAULT_KNOBS), False


def _need(fld, where: dict, keys, prefix: str) -> None:
    missing = [k for k in keys if not _number(where.get(k))]
    if missing:
        raise InputError(f"{registry.INFOTAXIS}: model = known needs a generated field's "
                          f"knobs, and field {fld.name!r}'s metadata has no number "
                          f"{prefix}{missing[0]}")


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


# the rules of the knobs a user gives (validate), for the oracle's: NaN or a zero diffusivity
# would search on silently with NaN physics
_RULES = {"current": (lambda v: v >= 0, ">= 0"), "heading": (lambda v: True, "finite"),
          "diffusivity": (lambda v: v > 0, "> 0"), "threshold": (lambda v: 0 < v < 1, "in (0, 1)")}


def _checked(fld, knobs: dict) -> dict:
    for k, v in knobs.items():
        rule, text = _RULES[k]
        if not (_number(v) and math.isfinite(v) and rule(v)):
            raise InputError(f"{registry.INFOTAXIS}: model = known reads {k} = {v!r} from field "
                              f"{fld.name!r}'s metadata; the oracle needs it finite and {text}")
    return knobs


@lru_cache(maxsize=32)
def _say_defaults(name: str) -> None:
    print(f"infotaxis: field {name!r} has no plume knobs for the oracle; using the defaults "
          + ", ".join(f"{k} {v}" for k, v in DEFAULT_KNOBS.items()), file=sys.stderr)


def physics(fld, cfg: InfotaxisConfig) -> pb.Physics:
    """The hypotheses the searcher holds: the oracle's one, or K drawn from the prior."""
    if cfg.model == "inferred":
        phys = pb.draw(cfg.prior(), cfg.hypotheses)
        if cfg.marginal() and cfg.threshold is not None:  # tau known: release = tau / contrast
            tau = np.full(phys.count, float(cfg.threshold))
            phys = phys._replace(release=tau / phys.threshold, threshold=tau)
        return phys
    if cfg.model == "fitted":
        from mbmarl.algos.plume_fit import fitted_physics

        return fitted_physics(fld, cfg)
    knobs, known = field_knobs(fld, cfg.given())
    if not known and len(cfg.given()) < len(DEFAULT_KNOBS):
        _say_defaults(fld.name)
    return pb.one(knobs | cfg.given() | {"release": 1.0})


def is_marginal(cfg: InfotaxisConfig) -> bool:
    """Whether the belief integrates the release out: the default, unless the user gave the
    sensor's threshold (which with each hypothesis's contrast fixes the release) or the oracle
    of the generator's knobs (relative to the field's maximum) is asked for."""
    return cfg.marginal() and cfg.threshold is None and cfg.model != "known"
