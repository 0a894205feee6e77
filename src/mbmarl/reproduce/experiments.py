"""The paper's experiments (Sect. III) as lists of cells, at three scales.

Every experiment's cells are ordinary run configurations (:mod:`mbmarl.pipeline.run_config`) with
one seed each; two experiments that need the same configuration share its cell (the key is the
resolved configuration). The paper's settings are in :data:`EXPERIMENTS`; a scale
(:mod:`mbmarl.reproduce.scales`) only sets the episode counts, trial counts and, for ``smoke``,
tiny networks.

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

from mbmarl.algos.registry import BCQ, GRADIENT, MAAC, MBMARL, REINFORCE
from mbmarl.deploy.embedded import EMBEDDED_TEST
from mbmarl.reproduce.cells import Cell
from mbmarl.reproduce.scales import Scale, config
from mbmarl.settings.defaults import MAX_STEPS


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
    grid = {"env": "grid", "interval": 20, "max_steps": scale.base.get("max_steps", MAX_STEPS)}
    out = {f"n={n}": _cells(scale, seeds, agents=n, algorithms=[MBMARL, MAAC, REINFORCE],
                            **grid) for n in (4, 6)}
    out |= {f"behaviors={b}": _cells(scale, seeds, behaviors=b, algorithms=[MBMARL], **grid)
            for b in (3, 4, 5)}
    return out


def fig10(scale, seeds):
    return {start: _cells(scale, seeds, env=f"two-region-{start}", agents=1,
                          algorithms=[MBMARL, BCQ]) for start in ("blue", "green")}


def embedded(scale, seeds):
    test = EMBEDDED_TEST
    cfg = config(scale, agents=test["agents"], p=test["comm_loss"],
                 interval=test["switch_interval"], algorithms=[MBMARL])
    extra = {"missions": scale.embedded_missions, "comm_loss": test["comm_loss"],
             "switch_interval": test["switch_interval"],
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
    "embedded": (f"the embedded test: {EMBEDDED_TEST['agents']} agents, p "
                 f"{EMBEDDED_TEST['comm_loss']}, interval {EMBEDDED_TEST['switch_interval']}, "
                 "time per mission", embedded),
}
LEFT_OUT = {"fig9": "needs Unreal Engine 4.26 and AirSim (BlueROV emulation): not reproducible "
                    "here"}
