"""The science study (``mbmarl reproduce --study science``): why MBMARL loses on our default
field, question by question, every controller under the same evaluation protocol.

Every cell is an ordinary run (4 agents, p 0.5, interval 10, 3 behaviors, the default field)
that trains MBMARL and evaluates, at the same agent count and on the same starts, MBMARL, its
two ablations (uniform random switching among the same behaviors; the single behavior the
filter scored highest), plain BCQ and gradient ascent, each greedy and with epsilon 0.05 on
actions. The questions, one table each:

- ``selector``: does the learned selector beat random switching and the best single behavior?
- ``filter``: the paper's filter (above-median reward, then largest KLV) against the top n by
  score and "diverse among the good" (within a margin of the best, then largest KLV), scored
  by the paper's reward or by success;
- ``noise``: R&ESN noise scale 0.03 / 0.1 / 0.3 / 1 (the paper) and a scale calibrated at every
  R&ESN so that the copies agree with BCQ's action on 80 % of the test states;
- ``data``: how success depends on the number of collection episodes;
- ``epochs``: BCQ trained past the point where the pool is full;
- ``robust``: candidates for our preset (``robust`` and it with a shorter switch interval or
  three times the data), each against plain BCQ and gradient ascent on the default field;
- ``target``: our preset against plain BCQ and gradient ascent at twice the seeds, a second
  look taken because at 10 seeds the CIs overlapped (reported beside the first);
- ``fresh``: our preset against plain BCQ and gradient ascent on seeds 200-209, which no
  choice was made on (the ``target`` cells reuse the seeds the preset was chosen on);
- ``infotaxis``: the model-based state of the art beside gradient ascent on every field, one
  agent and four (p 0, 0.5, 1), and space-aware; MBMARL's presets on the same fields are the
  ``fields`` cells;
- ``fields``: every preset (``paper``, and ours) unchanged on the default field, on another
  seed of its generator with other knobs, and on a user-style survey CSV (an irregular, offset
  point cloud), made by ``results/science/fields/make_fields.sh``;
- ``unknown-plume``: infotaxis as a user has it (the plume's knobs withheld, inferred with the
  source) against the knobs given, beside gradient ascent, on those fields and two held out.

Each question's first condition is the base (the paper's filter, noise 1, the scale's data),
the same cells as ``selector``; the answers compare every other condition with it.
"""

from __future__ import annotations

from mbmarl.algos.registry import (
    BCQ,
    BEST_BEHAVIOR,
    GRADIENT,
    INFOTAXIS,
    MBMARL,
    RANDOM_SWITCH,
)
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import config

CONTROLLERS = [MBMARL, RANDOM_SWITCH, BEST_BEHAVIOR, BCQ, GRADIENT]
SEEDS = {"smoke": 1, "quick": 10, "paper": 10}  # at least 10 where it is meant to decide


def _cells(scale, seeds, algorithms=CONTROLLERS, **more) -> list[Cell]:
    cfg = config(scale, algorithms=algorithms, **more)
    return [Cell("run", cfg, s, {}) for s in seeds]


def selector(scale, seeds):
    return {"base": _cells(scale, seeds)}


def filter_(scale, seeds):
    return {"paper (reward)": _cells(scale, seeds),
            "top (reward)": _cells(scale, seeds, offline={"filter": "top"}),
            "top (success)": _cells(scale, seeds, offline={"filter": "top", "score": "success"}),
            "diverse-good (success)": _cells(scale, seeds, offline={
                "filter": "diverse-good", "score": "success", "filter_margin": 0.1})}


def noise(scale, seeds):
    out = {"scale 1 (paper)": _cells(scale, seeds)}
    out |= {f"scale {s}": _cells(scale, seeds, offline={"noise_scale": s})
            for s in (0.3, 0.1, 0.03)}
    out["agreement 0.8"] = _cells(scale, seeds, offline={"noise_agreement": 0.8})
    return out


def data(scale, seeds):
    base = scale.base.get("collect", {}).get("episodes", 100)
    return {f"{base} episodes": _cells(scale, seeds),
            f"{base * 3} episodes": _cells(scale, seeds, collect={"episodes": base * 3})}


def epochs(scale, seeds):
    return {"until the pool is full": _cells(scale, seeds),
            "18 epochs": _cells(scale, seeds, offline={"epochs": 18})}


def robust(scale, seeds):
    """Our preset and its candidate successors; every condition changes the preset only."""
    from mbmarl.pipeline.presets import preset_values

    base = scale.base.get("collect", {}).get("episodes", 100)
    ours = preset_values("robust")
    out = {"robust": _cells(scale, seeds, **ours)}
    for interval in (5, 2):
        out[f"robust, interval {interval}"] = _cells(
            scale, seeds, **ours, selector={"switch_interval": interval})
    out[f"robust, {base * 3} episodes"] = _cells(
        scale, seeds, **ours, collect={"episodes": base * 3})
    return out


FIELDS = {  # the default field and two it was not tuned on (results/science/fields/)
    "default": None,
    "plume-b": "results/science/fields/plume-b.npz",
    "survey-c": "results/science/fields/survey-c.csv",
}


FIELD_PRESETS = ("paper", "robust")  # the methods' presets ("smoke" only checks the machinery)


def fields(scale, seeds):
    """Every preset (the paper's and ours) unchanged on every field."""
    from mbmarl.pipeline.presets import preset_values

    out = {}
    for label, path in FIELDS.items():
        for name in FIELD_PRESETS:
            more = {"field": path} if path else {}
            out[f"{name} @ {label}"] = _cells(scale, seeds, **{**preset_values(name), **more})
    return out


def target(scale, seeds):
    """The preset's target (CIs apart from plain BCQ's and gradient ascent's) at twice the
    study's seeds; the first half are the ``robust`` cells."""
    from mbmarl.pipeline.presets import preset_values

    more = list(range(2 * len(seeds)))
    return {f"robust, {len(more)} seeds": _cells(scale, more, **preset_values("robust"))}


FRESH_FIRST_SEED = 200  # after every seed our preset was chosen (0-9) or looked at (10-19) on


def fresh(scale, seeds):
    """Our preset against plain BCQ and gradient ascent on seeds disjoint from every seed it
    was chosen or judged on (planned in results/budget/PLAN.md, family C)."""
    from mbmarl.pipeline.presets import preset_values

    more = list(range(FRESH_FIRST_SEED, FRESH_FIRST_SEED + len(seeds)))
    return {f"robust, seeds {more[0]}-{more[-1]}": _cells(scale, more,
                                                          **preset_values("robust"))}


INFOTAXIS_TRIALS = 4  # per seed: a belief per agent makes infotaxis ~1000x slower per step
INFOTAXIS_COARSENING = 3.0  # belief cells of 3 field spacings: ~27x fewer cells in 3D


# the searcher of these cells (before issue 21): the generator's knobs, Manhattan distance,
# the +1/2 of our first reading of the space-aware objective
ORACLE_BEFORE_21 = {"model": "known", "distance": "manhattan", "aware_offset": 0.5}


def _searcher_cells(scale, seeds, info, agents=4, p=0.5, path=None):
    """Infotaxis and gradient ascent on the same starts; no training, so no data set, and one
    "online" episode (a searcher that does not learn has its reward curve from those)."""
    trials = min(INFOTAXIS_TRIALS, scale.base.get("eval_trials", INFOTAXIS_TRIALS))
    more = {"field": path} if path else {}
    info = {"amplitude": "prior", **info}  # the searcher these cells ran (before issue 34)
    return _cells(scale, seeds, algorithms=[INFOTAXIS, GRADIENT], agents=agents, p=p,
                  eval_trials=trials, online_episodes=1, infotaxis=info, **more)


def infotaxis(scale, seeds):
    """The oracle searcher (the generator's knobs) and gradient ascent on every field."""
    setups = {"1 agent": (1, 0.5, False), "4 agents, p 0": (4, 0.0, False),
              "4 agents, p 0.5": (4, 0.5, False), "4 agents, p 1": (4, 1.0, False),
              "space-aware, 4 agents, p 0.5": (4, 0.5, True)}
    out = {}
    for label, path in FIELDS.items():
        for name, (agents, p, aware) in setups.items():
            info = {"belief_coarsening": INFOTAXIS_COARSENING, "space_aware": aware,
                    **ORACLE_BEFORE_21}
            out[f"{name} @ {label}"] = _searcher_cells(scale, seeds, info, agents, p, path)
    return out


UNKNOWN_FIRST_SEED = 300  # the searcher's choices were made on other starts (docs/worlds.md)
HELD_OUT = {"plume-d": "results/unknown-plume/fields/plume-d.npz",
            "plume-e": "results/unknown-plume/fields/plume-e.npz"}
# survey-c's generator knobs (results/science/fields/make_fields.sh): what a user who knew
# them would pass, since the CSV carries none
SURVEY_KNOBS = {"current": 0.063, "heading": -0.2, "diffusivity": 0.11, "threshold": 0.001}


def unknown_plume(scale, seeds):
    """The default searcher with the plume's knobs withheld against the knobs given (the
    oracle's; on survey-c the true knobs by hand) and gradient ascent, 4 agents at p 0.5, on
    every field and two held out, on seeds no choice of the searcher was made on."""
    more = list(range(UNKNOWN_FIRST_SEED, UNKNOWN_FIRST_SEED + len(seeds)))
    out = {}
    for label, path in (FIELDS | HELD_OUT).items():
        given = {"model": "known"} | (SURVEY_KNOBS if label == "survey-c" else {})
        out[f"withheld @ {label}"] = _searcher_cells(scale, more, {}, path=path)
        out[f"given @ {label}"] = _searcher_cells(scale, more, given, path=path)
    return out


EXPERIMENTS = {
    "selector": ("learned selector vs random switching vs the best single behavior", selector),
    "filter": ("which behavior filter", filter_),
    "noise": ("which R&ESN noise", noise),
    "data": ("success vs the size of the offline data set", data),
    "epochs": ("BCQ epochs", epochs),
    "robust": ("candidates for our preset, against plain BCQ and gradient ascent", robust),
    "target": ("our preset against plain BCQ and gradient ascent at twice the seeds", target),
    "fresh": ("our preset against plain BCQ and gradient ascent on fresh seeds (200-209)",
              fresh),
    INFOTAXIS: ("infotaxis (single, cooperative over the lossy link, space-aware) and "
                  "gradient ascent on every field", infotaxis),
    "fields": ("every preset on the default field and on two fields it was not tuned on",
               fields),
    "unknown-plume": ("infotaxis with the plume's knobs withheld (inferred) and given, beside "
                      "gradient ascent, on every field and two held out (seeds 300-309)",
                      unknown_plume),
}
