"""Named run configurations, one flag away (``mbmarl run --preset NAME``).

A preset is a set of option values applied first; a config file, the flags and ``--set`` then
override them, and the run's ``config.json`` records the preset's name beside the resolved
values. ``paper`` is the paper's hyperparameters exactly: the defaults of every section
(two-layer networks of 256, lr 0.001, gamma 0.99 where the paper gives no other, the selector's
gamma 0.95, 3 behaviors, R&ESN noise at the layer's mean absolute weight, the paper's filter,
switch interval 10, p 0.5). Presets that are ours say so, and why, in their description.
"""

from __future__ import annotations

from typing import NamedTuple

from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, REINFORCE
from mbmarl.support.errors import InputError


class Preset(NamedTuple):
    values: dict
    about: str


PRESETS: dict[str, Preset] = {
    "paper": Preset({}, "the paper's hyperparameters exactly (the defaults)"),
    # ours: the science study's best single changes combined (results/science/report.md):
    # R&ESN noise at 0.1 of the paper's scale (the "noise" question) and the filter keeping the
    # n pool models that found the source most often (the "filter" question)
    "robust": Preset({"offline": {"noise_scale": 0.1, "filter": "top", "score": "success"}},
                     "ours: R&ESN noise scale 0.1, the filter keeps the n most successful pool "
                     "models (the science study's best noise and filter, combined)"),
    # ours: the earlier default job, every baseline beside MBMARL at 100 episodes per phase
    # (docs/pipeline.md's table of the main job was made with it; about 5 minutes here)
    "table": Preset({"algorithms": [MBMARL, BCQ, MAAC, REINFORCE, GRADIENT],
                     "online_episodes": 100, "eval_trials": 100, "collect": {"episodes": 100}},
                    "ours: the full comparison, MBMARL, plain BCQ, MAAC, REINFORCE and gradient "
                    "ascent, 100 collection, online and evaluation episodes (the paper's "
                    "hyperparameters)"),
    # ours: the whole pipeline in seconds of work after compiling, to see that it runs (the
    # numbers mean nothing): 2 agents, 50-step episodes, tiny networks, one seed
    "smoke": Preset({"agents": 2, "max_steps": 50, "seeds": 1, "online_episodes": 4,
                     "eval_trials": 4, "chunk": 2, "checkpoint_every": 2,
                     "collect": {"episodes": 4, "hidden": [16], "batch_size": 8,
                                 "learning_starts": 16},
                     "offline": {"pool_size": 4, "replicas": 2, "resn_every": 1,
                                 "eval_episodes": 2, "test_states": 50, "bcq_eval_episodes": 2,
                                 BCQ: {"hidden": [16], "batch_size": 16}},
                     "selector": {"hidden": [16], "batch_size": 8},
                     MAAC: {"actor_hidden": [8], "critic_hidden": [8, 8],
                              "learning_starts": 8, "batch_size": 8, "train_every": 2},
                     REINFORCE: {"hidden": 16}},
                    "ours, not a method: the whole pipeline on tiny settings in seconds of work "
                    "after compiling (the numbers mean nothing)"),
}


def preset_values(name: str) -> dict:
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    import copy

    return copy.deepcopy(PRESETS[name].values)
