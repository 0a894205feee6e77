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

from mbmarl.errors import MbmarlError


class Preset(NamedTuple):
    values: dict
    about: str


PRESETS: dict[str, Preset] = {
    "paper": Preset({}, "the paper's hyperparameters exactly (the defaults)"),
}


def preset_values(name: str) -> dict:
    if name not in PRESETS:
        raise MbmarlError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    import copy

    return copy.deepcopy(PRESETS[name].values)
