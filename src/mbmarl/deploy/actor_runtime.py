"""The robot side of the learned baselines whose agents act on their own state alone (MAAC's
actors, REINFORCE's policies), numpy alone: each agent's own network, greedy::

    agent = ActorAgent(params, out, index=i)   # params: the agent's MLP (scale, layers)
    action = agent.start(own_state)
    while not done:
        ...move by `action`, read the sensor -> own_state...
        action = agent.decide(own_state)      # receive(sender, state) is accepted and unused

``out = "tanh"`` (MAAC: its actor's output is squashed, and saturated outputs tie, broken to the
lowest index as the compiled ``argmax`` breaks them), ``"none"`` (REINFORCE's logits) or
``BCQ`` (plain BCQ, Eq. 1: ``params`` its Q and generative networks, shared by every agent, and
``tau`` its filter).
Imports numpy and the standard library only.
"""

from __future__ import annotations

import numpy as np

from mbmarl.deploy.belief_runtime import message
from mbmarl.deploy.bundle_files import BundleError
from mbmarl.deploy.memory_runtime import check_state
from mbmarl.deploy.runtime import mlp
from mbmarl.support.names import BCQ

OUTS = ("tanh", "none", BCQ)


def check_actors(tree, n: int, d: int, a: int, out, where: str) -> dict:
    """The agents' networks stacked ``[n, ...]`` (plain BCQ: its two networks, one for every
    agent), each a scale and layers whose sizes chain ``D -> ... -> A``; a
    :class:`BundleError` line otherwise."""
    if out not in OUTS:
        raise BundleError(f"{where}: actor_out must be one of {', '.join(OUTS)}, got {out!r}")
    if out == BCQ:
        if not isinstance(tree, dict):
            raise BundleError(f"{where}: missing actor/q and actor/g")
        return {k: _check_mlp(tree.get(k), (), d, a, f"{where}: actor/{k}") for k in "qg"}
    return _check_mlp(tree, (n,), d, a, f"{where}: actor")


def _check_mlp(tree, lead: tuple, d: int, a: int, where: str) -> dict:
    """An MLP (a leading ``lead`` axis on every array): ``scale [*lead, D]``, layers
    ``w [*lead, in, out]``, ``b [*lead, out]`` chaining ``D -> ... -> A``."""
    layers = tree.get("layers") if isinstance(tree, dict) else None
    scale = tree.get("scale") if isinstance(tree, dict) else None
    if not isinstance(scale, np.ndarray) or scale.shape != (*lead, d) or not isinstance(
            layers, list) or not layers:
        raise BundleError(f"{where}/scale must be {[*lead, d]} and {where}/layers a list")
    if not (scale > 0).all():
        raise BundleError(f"{where}/scale must be positive")
    width = d
    for k, layer in enumerate(layers):
        w = layer.get("w") if isinstance(layer, dict) else None
        b = layer.get("b") if isinstance(layer, dict) else None
        if not isinstance(w, np.ndarray) or w.ndim != len(lead) + 2 or \
                w.shape[:-1] != (*lead, width) or not isinstance(b, np.ndarray) or \
                b.shape != (*lead, w.shape[-1]):
            raise BundleError(f"{where}/layers/{k} must be w {[*lead, width, 'H']} and b "
                              f"{[*lead, 'H']}")
        width = w.shape[-1]
    if width != a:
        raise BundleError(f"{where}: {width} outputs, the bundle says {a} actions")
    return {"scale": scale, "layers": layers}


def agent_params(stacked: dict, i: int) -> dict:
    return {"scale": stacked["scale"][i],
            "layers": [{"w": ly["w"][i], "b": ly["b"][i]} for ly in stacked["layers"]]}


class ActorAgent:
    """One agent's own network, greedy on its own state."""

    def __init__(self, params: dict, out: str = "none", index: int = 0, num_agents=None,
                 obs_dim: int = 4, tau: float = 0.0):
        self.params, self.out, self.tau = params, out, float(tau)
        self.index, self.num_agents, self.obs_dim = int(index), num_agents, int(obs_dim)

    def receive(self, sender: int, state) -> None:
        message(self, sender, state)  # checked as every agent checks it; the actor reads none

    def start(self, own_state) -> int:
        return self.decide(own_state)

    def decide(self, own_state) -> int:
        own = check_state(own_state, self.obs_dim, "own state", ())
        with np.errstate(all="ignore"):  # an overflow is refused just below
            if self.out == BCQ:  # Eq. 1: argmax of Q over the actions G admits
                return int(self._bcq(own))
            z = mlp(self.params, own)
            if self.out == "tanh":
                z = np.tanh(z)
        if not np.isfinite(z).all():
            raise BundleError(f"agent {self.index}'s actor gave NaN or inf")
        return int(np.argmax(z))

    def _bcq(self, own):
        from mbmarl.deploy.runtime import bcq_action

        action, masked = bcq_action(self.params["q"], self.params["g"], self.tau, own)
        if not np.isfinite(masked).any():
            raise BundleError(f"agent {self.index}'s BCQ admitted no action with a finite value")
        return action
