"""The paper's experiments (Sect. III) as lists of cells, at three scales.

Every experiment's cells are ordinary run configurations (:mod:`mbmarl.pipeline.config`) with
one seed each; two experiments that need the same configuration share its cell (the key is the
resolved configuration). The paper's settings are in :data:`EXPERIMENTS`; a scale only sets the
episode counts, trial counts and, for ``smoke``, tiny networks.

Where the paper is ambiguous:
- Fig. 5: the caption says switch interval 10, the text 20; we run the caption's 10.
- Fig. 4(a), 4(b) use the 4-agent Fig. 5 cells (3 behaviors, p 0.5, interval 10): the paper
  states no other setting for them.
- Fig. 4(c), 7: 4 agents (the paper names no agent count for 4(c)).
- Fig. 8 (environment 2): the steps for 3, 4, 5 behaviors are measured with 4 agents, p 0.5,
  interval 20 and the run's greedy evaluation trials (the paper: "20 independent tests").
- Fig. 10: the field experiment's two starts (near blue, near green) with one agent; "single
  behavior" is plain BCQ, "multi-behavior" MBMARL (3 behaviors); the paper's real robot and
  real field are replaced by the two-region probability field.
- The embedded test runs on this machine's CPU, not a Jetson TX2.
- Fig. 9 needs Unreal Engine and AirSim: left out.
"""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, REINFORCE
from mbmarl.reproduce.cells import Cell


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
    "smoke": Scale("smoke", 1, _TINY, 4, 4, 1, 200, 20.0),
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


def config(scale: Scale, agents=4, p=0.5, interval=10, behaviors=3, algorithms=ALL4,
           env="plume", **more) -> dict:
    own = {"env": env, "agents": agents, "algorithms": list(algorithms), "comm": {"loss": p},
           "selector": {"switch_interval": interval}, "offline": {"behaviors": behaviors}}
    if behaviors > 3:  # the pool must hold at least the behaviors (default pool 12)
        own["offline"]["pool_size"] = max(12, 2 * behaviors)
    return _merge(_merge(scale.base, own), more)


def _cells(scale: Scale, seeds, **kw) -> list[Cell]:
    cfg = config(scale, **kw)
    return [Cell("run", cfg, s, {"action_states": scale.action_states}) for s in seeds]


def fig4a(scale, seeds):
    return {"n=4": _cells(scale, seeds)}


fig4b = fig4a


def fig4c(scale, seeds):
    return {f"behaviors={b}": _cells(scale, seeds, behaviors=b, interval=50,
                                     algorithms=[MBMARL]) for b in (3, 4, 5, 6)}


def fig5(scale, seeds):
    return {f"n={n}": _cells(scale, seeds, agents=n) for n in (2, 4, 6)}


def fig6(scale, seeds):
    return {f"p={p}": _cells(scale, seeds, p=p, interval=20, algorithms=[MBMARL, MAAC])
            for p in (0.8, 0.5, 0.2)}


def fig7ab(scale, seeds):
    return {f"interval={k}": _cells(scale, seeds, interval=k, algorithms=[MBMARL])
            for k in (2, 5, 10, 20, 50)}


def fig7c(scale, seeds):
    return {f"behaviors={b},p={p}": _cells(scale, seeds, behaviors=b, p=p,
                                           algorithms=[MBMARL])
            for b in (3, 4, 5) for p in (0.2, 0.5, 0.8)}


def table_ga(scale, seeds):
    return {"n=4": _cells(scale, seeds, behaviors=4, algorithms=[MBMARL, GRADIENT],
                          eval_trials=scale.ga_trials)}


def fig8(scale, seeds):
    grid = {"env": "grid", "interval": 20, "max_steps": scale.base.get("max_steps", 1000)}
    out = {f"n={n}": _cells(scale, seeds, agents=n, algorithms=[MBMARL, MAAC, REINFORCE],
                            **grid) for n in (4, 6)}
    out |= {f"behaviors={b}": _cells(scale, seeds, behaviors=b, algorithms=[MBMARL], **grid)
            for b in (3, 4, 5)}
    return out


def fig10(scale, seeds):
    return {start: _cells(scale, seeds, env=f"two-region-{start}", agents=1,
                          algorithms=[MBMARL, BCQ]) for start in ("blue", "green")}


def embedded(scale, seeds):
    cfg = config(scale, agents=6, p=0.8, interval=2, algorithms=[MBMARL])
    extra = {"missions": scale.embedded_missions, "comm_loss": 0.8, "switch_interval": 2,
             "timing_missions": scale.timing_missions, "action_states": scale.action_states}
    return {"n=6": [Cell("embedded", cfg, seeds[0], extra)]}  # a timing: one seed is enough


EXPERIMENTS = {
    "fig4a": ("action distribution of each behavior", fig4a),
    "fig4b": ("collection DQN vs MBMARL, average reward per agent per step", fig4b),
    "fig4c": ("reward vs episodes for 3, 4, 5, 6 behaviors (p 0.5, interval 50)", fig4c),
    "fig5": ("MBMARL, BCQ, MAAC, REINFORCE for 2, 4, 6 agents (p 0.5, interval 10)", fig5),
    "fig6": ("MBMARL vs MAAC for p = 0.8, 0.5, 0.2 (4 agents, interval 20)", fig6),
    "fig7ab": ("reward and steps to source vs switch interval (4 agents, p 0.5)", fig7ab),
    "fig7c": ("steps to source vs p for 3, 4, 5 behaviors (interval 10)", fig7c),
    "table_ga": ("gradient ascent vs MBMARL over 100 trials, same agents", table_ga),
    "fig8": ("environment 2 (30x30 grid): 4 and 6 agents; steps for 3, 4, 5 behaviors", fig8),
    "fig10": ("field experiment: single vs multi-behavior from the blue and green starts",
              fig10),
    "embedded": ("the embedded test: 6 agents, p 0.8, interval 2, time per mission", embedded),
}
LEFT_OUT = {"fig9": "needs Unreal Engine 4.26 and AirSim (BlueROV emulation): not reproducible "
                    "here"}


STUDIES = ("paper", "science", "budget")  # the paper's; ours (science, budget)


def study_experiments(study: str) -> dict:
    if study == "science":
        from mbmarl.reproduce import science

        return science.EXPERIMENTS
    if study == "budget":
        from mbmarl.reproduce import budget

        return budget.EXPERIMENTS
    return EXPERIMENTS


def study_seeds(scale: Scale, study: str, seeds: int | None = None,
                first: int | None = None) -> list[int]:
    """The seeds of a study's cells: ``seeds`` of them from ``first`` (defaults: the study's);
    the budget study refuses seeds an earlier study used or tuned on."""
    from mbmarl.reproduce import budget, science

    count = {"paper": scale.seeds, "science": science.SEEDS[scale.name],
             "budget": budget.SEEDS[scale.name]}[study] if seeds is None else seeds
    if first is None:
        first = budget.FIRST_SEED if study == "budget" else 0
    out = list(range(first, first + count))
    if study == "budget":
        budget.check_seeds(out)
    return out


def plan(scale: Scale, only=None, seeds: int | None = None, study: str = "paper",
         first_seed: int | None = None, budgets=None) -> dict:
    """``{experiment: {condition: [Cell, ...]}}`` for the chosen experiments."""
    table = study_experiments(study)
    seed_list = study_seeds(scale, study, seeds, first_seed)
    ids = list(table) if not only else only
    if study == "budget":
        return {e: table[e][1](scale, seed_list, budgets) for e in ids}
    return {e: table[e][1](scale, seed_list) for e in ids}
