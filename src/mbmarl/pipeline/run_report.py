"""What a run reports: the summary table (mean and 95 % CI over seeds), the metric files and the
figures. Algorithms appear in the order the run chose them."""

from __future__ import annotations

import csv

import numpy as np

from mbmarl.artifacts.folders import dumps, write_json
from mbmarl.core.metrics import mean_ci, to_records
from mbmarl.pipeline.behaviors import behavior_action_distributions
from mbmarl.pipeline.folder import RunFolder


def _cell(values) -> dict:
    vals = np.array([np.nan if v is None else v for v in values], float)
    m, h = mean_ci(vals)
    n = int((~np.isnan(vals)).sum())
    return {
        "mean": None if np.isnan(m) else float(m),
        "ci95": None if np.isnan(h) or n < 2 else float(h),  # over one seed: undefined
        "per_seed": [None if np.isnan(v) else float(v) for v in vals],
    }


def summarize_run(cfg, algos, online: dict, evaluation: dict) -> dict:
    """Mean and 95 % CI over seeds of each algorithm's final reward and evaluation."""
    table = {}
    for algo in algos:
        row = {"label": algo.label(cfg.section(algo)) if algo.label else algo.name}
        if algo.name in online:
            r = online[algo.name]["avg_reward"]  # [K, E]
            last = max(1, int(round(cfg.final_fraction * r.shape[1])))
            row["final_avg_reward"] = _cell(r[:, -last:].mean(axis=1))
            m, h = mean_ci(online[algo.name]["success_any"].mean(axis=1))
            row["online_success_rate"] = {"mean": float(m), "ci95": float(h)}
        rows = evaluation[algo.name]
        row.update(protocol_cells(rows))
        if "explore" in rows[0]:
            row["explore"] = {"epsilon": rows[0]["explore"]["epsilon"],
                              **protocol_cells([r["explore"] for r in rows])}
        table[algo.name] = row
    return {
        "algorithms": table,
        "env": cfg.env,
        "seeds": cfg.seed_list,
        "online_episodes": cfg.online_episodes,
        "eval_trials": cfg.eval_trials,
        "eval_epsilon": cfg.eval_epsilon,
        "agents": cfg.agents,
        "comm_loss": cfg.comm.loss,
        "behaviors": cfg.offline.behaviors,
    }


PROTOCOL_KEYS = ("success_rate", "agent_success_rate", "mean_steps", "median_steps",
                 "censored_steps", "first_censored_steps", "revisit_fraction")


def protocol_cells(rows) -> dict:
    """Mean and 95 % CI over seeds of every number of the evaluation protocol."""
    return {key: _cell([r.get(key) for r in rows]) for key in PROTOCOL_KEYS}


def _pooled(rows) -> dict:
    trials = sum(r["trials"] for r in rows)
    k = sum(r["successes"] for r in rows)
    steps = [r["mean_steps"] * r["successes"] for r in rows if r["successes"]]
    return {
        "trials": trials,
        "successes": k,
        "success_rate": k / trials,
        "agent_success_rate": float(np.mean([r["agent_success_rate"] for r in rows])),
        "mean_steps": float(np.sum(steps) / k) if k else None,
        **{key: float(np.mean([r[key] for r in rows]))  # every seed has as many trials
           for key in ("censored_steps", "first_censored_steps") if key in rows[0]},
        "revisit_fraction": float(np.mean([r["revisit_fraction"] for r in rows])),
    }


def pooled_evaluation(evaluation: dict) -> dict:
    """Counts over all seeds per algorithm (what ``mbmarl evaluate`` prints), greedy and,
    where run, with the protocol's exploration (``explore``)."""
    out = {}
    for algo, rows in evaluation.items():
        out[algo] = {**_pooled(rows), "per_seed": rows}
        if "explore" in rows[0]:
            out[algo]["explore"] = {"epsilon": rows[0]["explore"]["epsilon"],
                                    **_pooled([r["explore"] for r in rows])}
    return out


CSV_KEYS = [
    "algo",
    "seed",
    "episode",
    "avg_reward",
    "success_any",
    "steps_to_find",
    "episode_length",
]


def write_metrics(folder: RunFolder, online: dict, seeds, evaluation: dict) -> None:
    folder.metrics.mkdir(parents=True, exist_ok=True)
    rows = []
    for algo, m in online.items():
        for i, s in enumerate(seeds):
            rows += to_records({k: v[i] for k, v in m.items() if k != "epsilon"}, s, algo)
    with open(folder.online_jsonl, "w") as fh:
        for row in rows:
            fh.write(dumps(row) + "\n")
    with open(folder.online_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_KEYS + ["success_per_agent"])
        for row in rows:
            w.writerow([row[k] for k in CSV_KEYS] + [";".join(str(int(x)) for x in row["success"])])
    write_json(folder.eval_json, evaluation)


def figures(folder: RunFolder, cfg, algos, online, collection_curves, behavior_sets, env) -> None:
    from mbmarl.reporting.plots import plot_action_distributions, plot_curves

    fig = folder.figures
    plot_curves(
        {a: m["avg_reward"] for a, m in online.items()},
        fig / "online_avg_reward.png",
        ylabel="average reward per agent per step",
        title=f"online training, {cfg.agents} agents, p = {cfg.comm.loss} (mean, 95 % CI over "
        f"{cfg.seeds} seeds)",
    )
    plot_curves(
        {a: m["success_any"].astype(float) for a, m in online.items()},
        fig / "online_success.png",
        ylabel="source found (any agent)",
        title="online training: success per episode (mean, 95 % CI)",
    )
    multi = [a.name for a in algos if a.learns_online and "behaviors" in a.needs]
    if collection_curves and multi:
        n = min(len(c) for c in collection_curves)
        curves = {"data collection (DQN)": np.stack([c[:n] for c in collection_curves])}
        curves.update({f"{name} (online)": online[name]["avg_reward"] for name in multi})
        plot_curves(
            curves,
            fig / "fig4b_collection_vs_mbmarl.png",
            ylabel="average reward per agent per step",
            title="Fig. 4(b): data-collection policy vs online training",
        )
    if behavior_sets:
        dist = behavior_action_distributions(behavior_sets[0], env, 20000)
        names = list(getattr(env, "action_names", range(env.num_actions)))
        plot_action_distributions(
            dist,
            names,
            fig / "fig4a_behaviors_seed0.png",
            title="Fig. 4(a): action distribution of each behavior (seed 0, 20,000 states)",
        )
