"""``mbmarl deploy simulate`` for a policy bundle with no model (a planner, ``infotaxis`` or
``gradient``; an actor, ``maac`` or ``reinforce``): each agent a numpy runtime agent, a
planner's random choices the compiled evaluation's own draws, so a
simulated mission is the compiled searcher's episode wherever no two moves tie to within
float32's rounding (:mod:`mbmarl.deploy.simulate` plays the link)."""

from __future__ import annotations

from functools import partial

import jax
import numpy as np

from mbmarl.deploy.simulate import Missions, Team, check_flight, fly_team
from mbmarl.support.errors import InputError
from mbmarl.support.names import BCQ, BELIEF_VALUE, GRADIENT, MAAC, REINFORCE, TRACKING_INFOTAXIS


def _infotaxis_draws(k, n: int, actions: int):
    """``[n, A]``: its act key split into link and ties, the ties split over agents."""
    per_agent = jax.random.split(jax.random.split(k)[1], n)
    return jax.vmap(lambda a: jax.random.uniform(a, (actions,)))(per_agent)


def _gradient_draws(k, n: int, actions: int):
    """``[n, 2, A]``: the Gumbel draws of its next probe and of a cast's new heading."""
    k_choose, k_cast = jax.random.split(k)
    return jax.numpy.stack([jax.random.gumbel(k_choose, (n, actions)),
                            jax.random.gumbel(k_cast, (n, actions))], axis=1)


DRAWS = {GRADIENT: _gradient_draws}  # else infotaxis's
# where the link is drawn from the act key: the act key itself (gradient ascent and the actors
# hear nothing; OTTO's world's searchers draw nothing else), else infotaxis's split
LINKS = {GRADIENT: "act", MAAC: "act", REINFORCE: "act", BCQ: "act", TRACKING_INFOTAXIS: "act",
         BELIEF_VALUE: "act"}
TRACKING = (TRACKING_INFOTAXIS, BELIEF_VALUE)  # OTTO's world: no draws (ties: the first)


@partial(jax.jit, static_argnums=(1, 2, 3, 4))
def planner_draws(keys, horizon: int, n: int, actions: int, algorithm: str):
    """``[M, T, n, ...]``: what the compiled searcher draws from each step's act key."""
    from mbmarl.core import loop

    one = DRAWS.get(algorithm, _infotaxis_draws)
    steps = jax.vmap(lambda k: loop.per_step_keys(k, horizon))(keys)
    return jax.vmap(jax.vmap(lambda k: one(k, n, actions)))(steps[:, :, 0])


class PlannerTeam(Team):
    """A planner bundle's agents, one numpy runtime agent each per mission, their random
    choices drawn as the compiled evaluation draws them (``prepare``)."""

    def __init__(self, pb, missions: int, n: int):
        from mbmarl.deploy.policy_bundle import planner_agent

        self.link = LINKS.get(pb.algorithm, "split")
        # a greedy network draws nothing, nor do OTTO's world's searchers (first of ties)
        self.draws_nothing = pb.actor is not None or pb.algorithm in TRACKING

        def team():
            if pb.actor is not None or pb.algorithm in (GRADIENT, *TRACKING):
                return [pb.agent(i) for i in range(n)]
            shared = {}  # a mission's infotaxis agents share what each place's readings give
            cls = planner_agent(pb.algorithm)
            return [cls(*pb.planner, i, n, pb.obs_dim, cache=shared) for i in range(n)]
        self.agents = [team() for _ in range(missions)]
        self.algorithm, self.num_actions = pb.algorithm, pb.num_actions
        self.belief = pb.planner is not None and pb.algorithm not in (GRADIENT, *TRACKING)
        self.draws, self.t = None, 0

    def prepare(self, keys, horizon: int) -> None:
        self.t = 0
        if not self.draws_nothing:
            self.draws = np.asarray(planner_draws(keys, horizon, len(self.agents[0]),
                                                  self.num_actions, self.algorithm))

    def _decide(self, o, arrived, first: bool):
        acts = np.empty(o.shape[:2], np.int64)
        acts[:] = 0
        for m, row in enumerate(self.agents):
            for i, agent in enumerate(row):
                if not (first or self.searching[m, i]):
                    continue  # done: it stays where it is, and its belief is no one's
                for j in range(len(row)):
                    if j != i and arrived[m, i, j]:
                        agent.receive(j, o[m, j])
                d = () if self.draws is None else (self.draws[m, self.t, i],)
                acts[m, i] = agent.start(o[m, i], *d) if first else agent.decide(o[m, i], *d)
        self.t += 1
        return acts

    def start(self, o, arrived):
        return self._decide(o, arrived, True)

    def step(self, o, arrived):
        return self._decide(o, arrived, False)

    def shown(self, t: int, arrived):
        if not self.belief:
            return arrived, {}
        pl = self.agents[0][0].planner
        w = np.exp(pl.logb.astype(np.float64) - pl.logb.max()).sum(0)
        return arrived, {"belief": w / w.sum()}


def planner_bytes(pb, missions: int, n: int, horizon: int) -> float:
    """What the agents hold over the missions flown at once (infotaxis: each agent's belief,
    its release statistics and temporaries, where it fused) and the draws."""
    per_agent = 64.0
    if pb.actor is not None:  # a layer's activations at a time
        nets = [pb.actor] if "layers" in pb.actor else list(pb.actor.values())
        per_agent = 8.0 * max(ly["w"].shape[-1] for net in nets for ly in net["layers"])
    elif pb.algorithm in TRACKING:  # the belief, one move's posteriors, the network's layer
        consts, _ = pb.planner
        per_agent = 4.0 * (3 * consts["table"][0].size + 2 * consts["table"].size)
    elif pb.algorithm != GRADIENT:
        consts, _ = pb.planner
        k, c = consts["log_q"].shape[0], consts["cells"].shape[1]
        per_agent = 4.0 * 8 * k * c + consts["points"].shape[0]
    return missions * n * (per_agent + 4.0 * 2 * horizon * pb.num_actions)


def fly_planner(pb, env, missions, comm_loss, seed, backend, record, progress=None) -> Missions:
    if backend != "numpy":
        raise InputError(f"{pb.root}: an {pb.algorithm} bundle has no ONNX graph; its runtime "
                          "is numpy (--backend numpy)")
    n, horizon = env.num_agents, int(env.max_steps)
    check_flight(missions, n, horizon, pb.obs_dim, 1, planner_bytes(pb, missions, n, horizon))
    team = PlannerTeam(pb, missions, n)
    m = fly_team(team, env, missions, comm_loss, seed, record, progress)
    m.actions = []
    if m.replay is not None and team.belief:
        m.replay["cells"] = team.agents[0][0].planner.c["cells"]
    return m
