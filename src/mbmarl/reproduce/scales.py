"""The three scales every study runs at (smoke, quick, paper) and the run configuration of a
cell at a scale: the scale's base options, then the cell's own."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.algos.registry import BCQ, MAAC, MBMARL, REINFORCE
from mbmarl.core.comm_config import MESSAGE_LOSS


@dataclass(frozen=True)
class Scale:
    name: str
    seeds: int
    base: dict  # run options every cell starts from
    ga_trials: int  # the 100-trial comparison's trials
    embedded_missions: int
    timing_missions: int
    action_states: int
    est_cell_s: float  # rough seconds per 4-agent cell on this project's 2-core CPU


_TINY = {  # greedy evaluation only: the smoke scale checks the machinery, in minutes
    "max_steps": 30, "online_episodes": 4, "eval_trials": 4, "chunk": 2, "eval_epsilon": 0.0,
    "collect": {"episodes": 4, "hidden": [16], "batch_size": 8, "learning_starts": 16},
    "offline": {"pool_size": 6, "replicas": 2, "resn_every": 1, "eval_episodes": 2,
                "test_states": 50, "bcq_eval_episodes": 2,
                BCQ: {"hidden": [16], "batch_size": 16}},
    "selector": {"hidden": [16], "batch_size": 8},
    MAAC: {"actor_hidden": [8], "critic_hidden": [8, 8], "learning_starts": 8,
             "batch_size": 8, "train_every": 2},
    REINFORCE: {"hidden": 16},
}

SCALES = {
    # a smoke cell is compiling, not stepping: fig5's three cells (2, 4, 6 agents, each its own
    # shapes) took 570 s beside other work; its estimate was 20 s a cell
    "smoke": Scale("smoke", 1, _TINY, 4, 4, 1, 200, 150.0),
    # quick: the paper's networks and 1000-step episodes, fewer episodes (about two hours)
    "quick": Scale("quick", 5, {"online_episodes": 60, "eval_trials": 50,
                                "collect": {"episodes": 60}}, 100, 50, 3, 20000, 90.0),
    "paper": Scale("paper", 10, {"online_episodes": 2000, "eval_trials": 100,
                                 "collect": {"episodes": 2000}}, 100, 500, 10, 20000, 3000.0),
}

ALL4 = [MBMARL, BCQ, MAAC, REINFORCE]


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def config(scale: Scale, agents=4, p=MESSAGE_LOSS, interval=10, behaviors=3, algorithms=ALL4,
           env="plume", **more) -> dict:
    own = {"env": env, "agents": agents, "algorithms": list(algorithms), "comm": {"loss": p},
           "selector": {"switch_interval": interval}, "offline": {"behaviors": behaviors}}
    if behaviors > 3:  # the pool must hold at least the behaviors (default pool 12)
        own["offline"]["pool_size"] = max(12, 2 * behaviors)
    return _merge(_merge(scale.base, own), more)


