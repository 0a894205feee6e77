"""The robot side of the learned baselines whose agents act on their own state alone (MAAC's
actors, REINFORCE's policies), numpy alone: each agent's own network, greedy::

    agent = ActorAgent(params, out, index=i)   # params: the agent's MLP (scale, layers)
    action = agent.start(own_state)
    while not done:
        ...move by `action`, read the sensor -> own_state...
        action = agent.decide(own_state)      # receive(sender, state) is accepted and unused

``out = "tanh"`` (MAAC: its actor's output is squashed, and saturated outputs tie, broken to the
lowest index as the compiled ``argmax`` breaks them) or ``"none"`` (REINFORCE's logits).
Imports numpy and the standard library only.
"""

from __future__ import annotations

import numpy as np

from mbmarl.deploy.belief_runtime import message
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.memory_runtime import check_state
from mbmarl.deploy.runtime import mlp

OUTS = ("tanh", "none")


def check_actors(tree, n: int, d: int, a: int, out, where: str) -> dict:
    """The agents' networks stacked ``[n, ...]``: a scale ``[n, D]`` and layers whose sizes
    chain ``D -> ... -> A``; a :class:`BundleError` line otherwise."""
    if out not in OUTS:
        raise BundleError(f"{where}: actor_out must be one of {', '.join(OUTS)}, got {out!r}")
    layers = tree.get("layers") if isinstance(tree, dict) else None
    scale = tree.get("scale") if isinstance(tree, dict) else None
    if not isinstance(scale, np.ndarray) or scale.shape != (n, d) or not isinstance(
            layers, list) or not layers:
        raise BundleError(f"{where}: actor/scale must be [{n}, {d}] and actor/layers a list")
    if not (scale > 0).all():
        raise BundleError(f"{where}: actor/scale must be positive")
    width = d
    for k, layer in enumerate(layers):
        w = layer.get("w") if isinstance(layer, dict) else None
        b = layer.get("b") if isinstance(layer, dict) else None
        if not isinstance(w, np.ndarray) or w.ndim != 3 or w.shape[:2] != (n, width) or \
                not isinstance(b, np.ndarray) or b.shape != (n, w.shape[2]):
            raise BundleError(f"{where}: actor/layers/{k} must be w [{n}, {width}, H] and b "
                              f"[{n}, H]")
        width = w.shape[2]
    if width != a:
        raise BundleError(f"{where}: the actors give {width} outputs, the bundle says {a} "
                          "actions")
    return {"scale": scale, "layers": layers}


def agent_params(stacked: dict, i: int) -> dict:
    return {"scale": stacked["scale"][i],
            "layers": [{"w": ly["w"][i], "b": ly["b"][i]} for ly in stacked["layers"]]}


class ActorAgent:
    """One agent's own network, greedy on its own state."""

    def __init__(self, params: dict, out: str = "none", index: int = 0, num_agents=None,
                 obs_dim: int = 4):
        self.params, self.out = params, out
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)

    def receive(self, sender: int, state) -> None:
        message(self, sender, state)  # checked as every agent checks it; the actor reads none

    def start(self, own_state) -> int:
        return self.decide(own_state)

    def decide(self, own_state) -> int:
        own = check_state(own_state, self.obs_dim, "own state", ())
        with np.errstate(all="ignore"):  # an overflow is refused just below
            z = mlp(self.params, own)
            if self.out == "tanh":
                z = np.tanh(z)
        if not np.isfinite(z).all():
            raise BundleError(f"agent {self.index}'s actor gave NaN or inf")
        return int(np.argmax(z))
