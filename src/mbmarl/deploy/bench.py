"""``mbmarl bench deploy BUNDLE``: the paper's embedded test (Sect. III: 500 missions, 6 agents,
p 0.8, switch interval 2; 78.7 s per mission on a Jetson TX2).

For each way of running the policy (the numpy runtime, onnxruntime, and JAX: its networks
compiled and called per decision, as a robot would, and the whole batched compiled evaluation):

- **success**: all ``missions`` missions flown at once (batched over missions) through that
  runtime's agents against the JAX environment; numpy and onnxruntime see the same link
  losses, so they must agree; JAX's compiled evaluation draws its own link losses;
- **time per decision**: ``timing_missions`` missions flown one at a time (batch 1, the robot's
  case), timing only the agents' ``receive`` / ``decide`` calls (message handling, the
  selector when due, the behavior) — never the environment;
- **time per mission**: time per decision x the mean decisions per mission of all missions
  (each agent's decisions until it reaches the source or the step limit), i.e. the controllers'
  compute for a mission of the n agents, run one after another on one core.

The paper's 78.7 s per mission on the TX2 includes whatever its robots' loop did besides the
policy (it does not say); our figures are the policy's compute only.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.core import loop
from mbmarl.deploy.embedded import EMBEDDED_TEST as PAPER
from mbmarl.deploy.runtime import NumpyModels
from mbmarl.deploy.simulate import Missions, OrtModels, bundle_env, fly, summary


class JaxModels:
    """The bundle's networks as jitted JAX functions, called once per decision."""

    def __init__(self, bundle):
        from mbmarl.algos.bcq import bcq_act
        from mbmarl.core.nets import apply_mlp

        stack = lambda trees: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)
        q, sel = stack(bundle.behaviors), stack(bundle.selectors)
        g, tau = jax.tree_util.tree_map(jnp.asarray, bundle.g), bundle.tau
        take = lambda tree, i: jax.tree_util.tree_map(lambda x: x[i], tree)
        self._act = jax.jit(lambda k, obs: bcq_act(take(q, k), g, obs, tau))
        self._values = jax.jit(lambda i, x: apply_mlp(take(sel, i), x))

    def behavior(self, k, obs):
        return np.asarray(self._act(k, obs))

    def selector_values(self, agent, inputs):
        return np.asarray(self._values(agent, inputs))


def _compiled_eval(bundle, env, missions, comm_loss, seed, interval):
    """The batched compiled MBMARL controller over the same starts: (summary, seconds)."""
    from mbmarl.algos.selector import SelectorConfig, mbmarl_controller
    from mbmarl.core.rollout import EpisodeResult, run_trials

    arrays = {
        "q": jax.tree_util.tree_map(lambda *x: jnp.stack(x), *bundle.behaviors),
        "g": bundle.g,
        "tau": jnp.float32(bundle.tau),
    }
    sel = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *bundle.selectors)
    ctl = mbmarl_controller(sel, arrays, SelectorConfig(switch_interval=interval), comm_loss)
    key = loop.phase_key(seed, "evaluate")
    run = lambda: jax.block_until_ready(
        run_trials(env, env.default_params(), ctl, key, missions, int(env.max_steps))
    )
    run()  # compile
    t0 = time.perf_counter()
    r: EpisodeResult = run()
    seconds = time.perf_counter() - t0
    m = Missions(np.asarray(r.success), np.asarray(r.steps), np.asarray(r.returns), [], 0, 0, 0)
    return summary(m), seconds


def bench_deploy(bundle, missions=PAPER["missions"], comm_loss=PAPER["comm_loss"],
                 switch_interval=PAPER["switch_interval"], seed=0,
                 timing_missions=10, field=None, log=print) -> dict:
    env = bundle_env(bundle, field)
    backends = {"numpy": NumpyModels, "onnxruntime": OrtModels, "jax": JaxModels}
    rows, sims = [], {}
    for name, models in backends.items():
        log(f"bench deploy: {name}: {missions} missions ...")
        # JAX's per-decision functions would compile anew for every batch size: its success
        # comes from the compiled evaluation below instead.
        if name != "jax":
            sims[name] = fly(bundle, env, missions, comm_loss, seed, models, switch_interval)
        fly(bundle, env, 1, comm_loss, seed, models, switch_interval)  # warm-up (compiles)
        decisions = seconds = 0.0
        for m in range(timing_missions):
            one = fly(bundle, env, 1, comm_loss, seed + 1 + m, models, switch_interval)
            decisions, seconds = decisions + one.decisions, seconds + one.controller_seconds
        per_decision = seconds / max(decisions, 1)
        per_mission = sims["numpy"].decisions / missions
        row = {"runtime": name, **(summary(sims[name]) if name in sims else {})}
        rows.append({
            **row,
            "decision_us": per_decision * 1e6,
            "mission_s": per_decision * per_mission,
            "decisions_per_mission": per_mission,
            "timed_decisions": int(decisions),
        })
        log(f"bench deploy: {name}: {per_decision * 1e6:.1f} us per decision")
    compiled, seconds = _compiled_eval(bundle, env, missions, comm_loss, seed, switch_interval)
    rows.append({"runtime": "jax-compiled-batch", **compiled, "mission_s": seconds / missions})
    same = all(np.array_equal(sims["numpy"].success, s.success) for s in sims.values())
    return {
        "bundle": str(bundle.root),
        "missions": missions,
        "agents": bundle.num_agents,
        "comm_loss": comm_loss,
        "switch_interval": switch_interval,
        "timing_missions": timing_missions,
        "runtimes_agree": bool(same),
        "results": rows,
        "paper": PAPER,
        "device": str(jax.devices()[0]),
    }
