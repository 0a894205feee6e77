"""Phase 3, the behavior selectors (Sect. II-C, Fig. 3, eq. 3): MBMARL online training.

Registered as the algorithm ``mbmarl`` (config section ``[selector]``; the message-loss
probability p comes from ``[comm]`` as a runtime value, so one compiled loop serves every p).

Each agent has its own selector C_theta, a Q-network over behavior ids whose input is the states
of all agents as this agent last received them (own current state first, then the others in
cyclic order; see :mod:`mbmarl.core.comm`). Every ``switch_interval`` steps the selector picks a
behavior (epsilon-greedy), which then acts (eq. 1) on the agent's own state until the next pick.

Training (after every environment step the agent takes, each agent on its own transitions;
an agent that has reached the source or failed stops adding and updating): the selector's MDP
runs at environment-step granularity with the held behavior as its action, so the transition of
step t is (input_t, b_t, r_t, input_t+1, b_t+1) with b_t+1 the behavior selected for the next
step (equal to b_t inside an interval). Eq. 3's target uses the value of the next selected
behavior, r + gamma C_target(s', b') (SARSA-style, as the paper writes it); ``target="max"`` uses
the Q-learning max instead. gamma = 0.95, the target network is loaded from C after every 100
updates (the shared core in :mod:`mbmarl.core.qlearn`), lr 0.001, one hidden layer of 256.

Choices the paper leaves open: epsilon starts at 0.9 and decays by 0.001 per selection (a pick
every ``switch_interval`` steps, not per environment step, so exploration lasts 900 picks) down
to a floor of 0.05; each agent keeps a replay buffer of its own last 10,000 transitions and
trains on a minibatch of 32 from it after every step; rewards are the agent's own rewards.

Ours (issue 35): ``behaviors`` names the candidates the selector picks among
(:mod:`mbmarl.algos.candidates`); the default, the BCQ behaviors alone, is the paper's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbmarl.algos import candidates as cands
from mbmarl.algos import registry
from mbmarl.algos.candidates import (
    bcq_actions,
    candidate_set,
    num_behaviors,  # noqa: F401  (its home; used from here)
    pick,
)
from mbmarl.algos.registry import Algorithm
from mbmarl.core import buffer as rb
from mbmarl.core import loop
from mbmarl.core.comm import CommState, comm_init, comm_step, selector_inputs
from mbmarl.core.nets import apply_mlp, init_mlp, mlp_sizes
from mbmarl.core.qlearn import QState, init_qstate, max_next, q_update, td_loss
from mbmarl.core.rollout import Controller
from mbmarl.support.errors import require


@dataclass(frozen=True)
class SelectorConfig:
    switch_interval: int = 10
    hidden: tuple[int, ...] = (256,)
    lr: float = 1e-3
    gamma: float = 0.95
    eps_start: float = 0.9
    eps_decay: float = 0.001  # per selection
    eps_floor: float = 0.05
    target_every: int = 100
    target: str = "sarsa"  # or "max"
    buffer_size: int = 10_000
    batch_size: int = 32
    # ours (issue 35): what the selector picks among; "behaviors": the BCQ behaviors (the
    # paper's), any other name a registered controller that acts per agent
    behaviors: tuple[str, ...] = cands.DEFAULT
    # not an option: the run's sections of the candidates, ((name, section), ...), set by the
    # run config (:meth:`with_sections`) so that a candidate acts as the run configures it
    sections: tuple = ()

    HIDDEN = ("sections",)  # fields no user sets, never written

    def with_sections(self, sections: Mapping) -> SelectorConfig:
        """This section with the candidates' sections taken from ``{section name: config}``."""
        got = []
        for name in self.behaviors:
            if name in registry.names():
                section = registry.get(name).config_section
                if section in sections:
                    got.append((name, sections[section]))
        return dataclasses.replace(self, sections=tuple(got))

    def to_dict(self) -> dict:
        """The options as a run's config.json writes them: ``behaviors`` only where it is not
        the default (so every config written before it reads and hashes the same)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in self.HIDDEN}
        if self.behaviors == cands.DEFAULT:
            del out["behaviors"]
        return out

    @property
    def sequential(self) -> bool:
        """A candidate evaluates trials one after another (infotaxis): so does the selector."""
        return cands.sequential(self.behaviors)

    def check_world(self, capabilities) -> None:
        cands.check_world(self.behaviors, capabilities)

    def validate(self):
        checks = {
            "switch_interval": self.switch_interval >= 1,
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "eps_start": 0 <= self.eps_start <= 1,
            "eps_decay": self.eps_decay >= 0,
            "eps_floor": 0 <= self.eps_floor <= 1,
            "target_every": self.target_every >= 1,
            "target": self.target in ("sarsa", "max"),
            "batch_size": self.batch_size >= 1,
            "buffer_size": self.buffer_size >= self.batch_size,
            "hidden": len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
        }
        require(checks, "selector", obj=self)
        cands.check(self.behaviors)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), "the selector (hidden, buffer_size, batch_size)")

    def memory_bytes(self, obs_dim=None, agents=1, behaviors=3, **_) -> float:
        """Per agent: a Q-network over all agents' states (with its target and Adam states),
        one update's activations and a replay buffer."""
        from mbmarl.settings import limits

        d = agents * (obs_dim or limits.OBS_DIM)
        others = [n for n in self.behaviors if n != cands.BEHAVIORS]
        behaviors = behaviors * (cands.BEHAVIORS in self.behaviors) + len(others)
        sizes = [d, *self.hidden, behaviors]
        per_agent = (limits.mlp_bytes(sizes) + limits.batch_bytes(self.batch_size, sizes)
                     + limits.buffer_bytes(self.buffer_size, 2 * d + 4))
        return float(agents) * per_agent


RUNTIME = ("switch_interval", "eps_start", "eps_decay", "eps_floor")


def settings_of(cfg: SelectorConfig, inputs) -> dict:
    """The runtime settings (:data:`RUNTIME`): ``inputs["settings"]`` where given (one value
    per seed or sweep cell, traced), the section's values otherwise."""
    given = inputs.settings if inputs is not None else {}
    return {k: given.get(k, getattr(cfg, k)) for k in RUNTIME}


def selector_epsilon(st: dict, picks):
    return jnp.maximum(st["eps_floor"], st["eps_start"] - st["eps_decay"] * picks)


class SelTransition(NamedTuple):
    obs: jax.Array  # selector input
    action: jax.Array  # behavior id
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    next_action: jax.Array


def sarsa_next(q_params, target_params, batch: SelTransition):
    """Eq. 3: the target network's value of the next *selected* behavior."""
    t = apply_mlp(target_params, batch.next_obs)
    return jnp.take_along_axis(t, batch.next_action[:, None].astype(jnp.int32), -1)[:, 0]


class PickState(NamedTuple):
    comm: CommState
    behavior: jax.Array  # [n] the behavior acting now
    inputs: jax.Array  # [n, n * D] selector inputs behind the last pick
    t: jax.Array  # steps since reset
    picks: jax.Array  # selections made so far (drives epsilon)


def behavior_actions(beh: dict, b, obs):
    """Agent i acts with behavior b[i] on its own observation (eq. 1)."""
    return pick(bcq_actions(beh, obs), b)


def candidates_of(cfg: SelectorConfig, beh, p, env) -> cands.CandidateSet:
    """The section's candidates (:func:`mbmarl.algos.candidates.candidate_set`)."""
    return candidate_set(cfg.behaviors, beh, p, env, cfg.sections)


def _choose(key, sel_params, inputs, eps):
    """Per-agent epsilon-greedy over behavior ids, each agent with its own network."""
    return loop.epsilon_greedy(key, jax.vmap(apply_mlp)(sel_params, inputs), eps)


def pick_init(key, sel_params, obs, eps) -> PickState:
    comm = comm_init(obs)
    inputs = selector_inputs(comm)
    b = _choose(key, sel_params, inputs, eps)
    return PickState(comm, b, inputs, jnp.zeros((), jnp.int32), jnp.ones((), jnp.int32))


def pick_keys(key):
    """``(link, choose)``: the sub-keys of one pick, the first for the link's draws (the robot
    runtime's simulator draws its link from it too)."""
    return jax.random.split(key)


def pick_next(key, ps: PickState, obs, sel_params, eps, p, switch_interval) -> PickState:
    """After a step: the new observations travel over the lossy link (each message lost with
    probability ``p``), then maybe a new pick."""
    k_comm, k_choose = pick_keys(key)
    comm = comm_step(k_comm, ps.comm, obs, p)
    inputs = selector_inputs(comm)
    t = ps.t + 1
    switch = t % switch_interval == 0
    b = jnp.where(switch, _choose(k_choose, sel_params, inputs, eps), ps.behavior)
    return PickState(comm, b, inputs, t, ps.picks + switch.astype(jnp.int32))


class MBMARLCarry(NamedTuple):
    sel: QState  # stacked over agents
    buf: rb.Buffer  # stacked over agents
    picks: jax.Array  # total selections so far (epsilon schedule across episodes)


def make_mbmarl(env, env_params, cfg: SelectorConfig | None = None):
    """Return (init(key, inputs) -> carry, run_chunk(carry, keys[C], inputs) -> (carry, metrics)).

    ``inputs``: a :class:`~mbmarl.core.inputs.RunInputs` with ``behaviors``
    (``BehaviorSet.arrays()``) and ``comm_loss`` p. Pure and vmappable
    over a leading seed axis of carry, keys and inputs (each seed its own behavior set and p).
    The selectors pick among ``cfg.behaviors`` (:mod:`mbmarl.algos.candidates`); an episode's
    state is (the picks, the candidates' states)."""
    cfg = cfg or SelectorConfig()
    cfg.validate()
    n, steps = env.num_agents, int(env.max_steps)
    in_dim = n * env.obs_dim
    optimizer = optax.adam(cfg.lr)
    scale = np.tile(env.obs_scale(), n)
    next_value = sarsa_next if cfg.target == "sarsa" else max_next
    update = partial(
        q_update,
        optimizer=optimizer,
        gamma=cfg.gamma,
        target_every=cfg.target_every,
        next_value=next_value,
    )

    def init(key, inputs):
        nb = cands.count(cfg.behaviors, inputs.behaviors)
        sel = jax.vmap(
            lambda k: init_qstate(init_mlp(k, mlp_sizes(in_dim, cfg.hidden, nb), scale), optimizer)
        )(jax.random.split(key, n))
        example = SelTransition(
            jnp.zeros(in_dim),
            jnp.zeros((), jnp.int32),
            jnp.zeros(()),
            jnp.zeros(in_dim),
            jnp.zeros((), bool),
            jnp.zeros((), jnp.int32),
        )
        return MBMARLCarry(
            sel, rb.init_per_agent(example, cfg.buffer_size, n), jnp.zeros((), jnp.int32)
        )

    def hooks(inputs):
        beh, p, st = inputs.behaviors, inputs.loss(), settings_of(cfg, inputs)
        candidates = candidates_of(cfg, beh, p, env)

        def begin(key, carry, obs):
            ps = pick_init(key, carry.sel.params, obs, selector_epsilon(st, carry.picks))
            return ps, candidates.init(key, obs)

        def act(key, carry, ep, obs):
            acts, states = candidates.act(key, ep[1], obs)  # every candidate, every step
            return pick(acts, ep[0].behavior), (ep[0], states)

        def learn(key, carry, ep, s: loop.Step):
            ps, states = ep
            k_pick, k_sample = jax.random.split(key)
            eps = selector_epsilon(st, carry.picks + ps.picks)
            ps2 = pick_next(k_pick, ps, s.next_obs, carry.sel.params, eps, p, st["switch_interval"])
            terminal = s.info["reached"] | s.info["failed"]
            tr = SelTransition(
                ps.inputs, ps.behavior, s.rewards, ps2.inputs, terminal, ps2.behavior
            )
            ps2 = loop.masked(s.active.any(), ps2, ps)  # after the end: no picks, no messages
            buf = rb.add_per_agent(carry.buf, tr, s.active)
            batches = rb.sample_per_agent(buf, k_sample, cfg.batch_size)
            new_sel, _ = jax.vmap(update)(carry.sel, batches)
            # an agent that is done has no step to learn from: no update (one per real step)
            sel = loop.masked((buf.size >= cfg.batch_size) & s.active, new_sel, carry.sel)
            return MBMARLCarry(sel, buf, carry.picks), (ps2, states), None

        def end(key, carry, ep, outs, state):
            carry = carry._replace(picks=carry.picks + ep[0].picks)
            return carry, {"epsilon": selector_epsilon(st, carry.picks),
                           **diagnostics(key, carry)}

        return loop.Hooks(begin, act, learn, end=end)

    def diagnostics(key, carry):
        """What TensorBoard shows of the learners: the TD loss and mean Q of each agent's
        selector on one replay minibatch drawn at the episode's end (no update; NaN while the
        buffer holds fewer than a minibatch), averaged over the agents that have one."""
        batches = rb.sample_per_agent(carry.buf, key, cfg.batch_size)
        loss, info = jax.vmap(
            lambda qs, b: td_loss(qs.params, qs.target, b, cfg.gamma, next_value)
        )(carry.sel, batches)
        return rb.mean_over_ready(carry.buf, cfg.batch_size,
                                  {"td_loss": loss, "q_values": info["q"]})

    return init, loop.stopping_chunks(env, env_params, hooks, steps)


def mbmarl_controller(sel_params, beh: dict, cfg: SelectorConfig, p, epsilon: float = 0.0,
                      switch_interval=None, env=None):
    """Trained selectors (greedy by default) picking behaviors over the lossy link (message
    loss ``p``); ``beh`` is :meth:`mbmarl.pipeline.behaviors.BehaviorSet.arrays` of the
    behavior set.
    ``switch_interval`` (may be traced) overrides the section's. Candidates other than the BCQ
    behaviors (``cfg.behaviors``) need the environment ``env``. Its state: (the picks, started,
    the candidates' states)."""
    interval = cfg.switch_interval if switch_interval is None else switch_interval
    candidates = candidates_of(cfg, beh, p, env)

    def init(key, obs):
        return (pick_init(key, sel_params, obs, epsilon), jnp.zeros((), bool),
                candidates.init(key, obs))

    def act(key, cs, obs):
        ps, started, states = cs  # obs: the reset state at the first call, then each step's
        ps = jax.lax.cond(
            started,
            lambda: pick_next(key, ps, obs, sel_params, epsilon, p, interval),
            lambda: ps,
        )
        acts, states = candidates.act(key, states, obs)  # every candidate, every step
        return pick(acts, ps.behavior), (ps, jnp.ones((), bool), states)

    # a replay shows each one's pick and which messages the last step's link delivered
    return Controller(init, act, lambda cs: {"behavior": cs[0].behavior,
                                             "received": cs[0].comm.received})


def label(name: str, cfg: SelectorConfig) -> str:
    """How tables name a switcher: its interval, and its candidates where not the default."""
    over = "" if cfg.behaviors == cands.DEFAULT else f" over {'+'.join(cfg.behaviors)}"
    return f"{name}{over} (interval {cfg.switch_interval})"


ALGORITHMS = [
    Algorithm(
        name=registry.MBMARL,
        bundle="mbmarl",
        summary="behavior selectors over the offline behaviors (the paper's method)",
        config=SelectorConfig,
        section="selector",
        needs=frozenset({"behaviors", "comm"}),
        make_trainer=make_mbmarl,
        params=lambda carry: carry.sel.params,
        label=lambda cfg: label(registry.MBMARL, cfg),
        shortcuts=("switch_interval",),
        runtime=RUNTIME,
        controller=lambda params, inputs, cfg, env: mbmarl_controller(
            params,
            inputs.behaviors,
            cfg,
            inputs.loss(),
            switch_interval=settings_of(cfg, inputs)["switch_interval"],
            env=env,
        ),
    )
]
