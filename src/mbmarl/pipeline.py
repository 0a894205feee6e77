"""``mbmarl run``: collect -> offline -> online for MBMARL, the baselines, evaluation, a run folder.

Per seed s (``seed`` .. ``seed + seeds - 1``): phase 1 collects a data set with the DQN (seed s),
phase 2 trains BCQ, R&ESN and the filter on it (seed s), phase 3 trains the behavior selectors
(seed s). MBMARL, MAAC and REINFORCE are trained for ``online_episodes`` episodes, all seeds at
once (vmapped); the plain BCQ policy and gradient ascent do not learn online and are run for
the same number of episodes so every algorithm has a curve. Then every algorithm is evaluated
greedily over ``eval_trials`` episodes with the same number of agents (success: any agent finds
the source). The run folder holds everything needed to reload, evaluate and plot:

    runs/<name>/config.json           the resolved config
    runs/<name>/summary.json          the results table (mean and 95 % CI over seeds)
    runs/<name>/metrics/online.jsonl  one row per (algorithm, seed, online episode)
    runs/<name>/metrics/online.csv    the same as CSV
    runs/<name>/metrics/eval.json     greedy evaluation per algorithm and seed
    runs/<name>/seed_<s>/dataset/     phase 1 data set       seed_<s>/behaviors/  phase 2
    runs/<name>/seed_<s>/params.npz   selectors, MAAC and REINFORCE parameters
    runs/<name>/figures/*.png         online curves with 95 % bands, Fig. 4(a), Fig. 4(b)
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path

import jax
import numpy as np

from mbmarl.algos import maac, reinforce
from mbmarl.algos.behavior_filter import greedy_controller
from mbmarl.algos.dqn import DQNConfig, collect
from mbmarl.algos.gradient import gradient_ascent
from mbmarl.algos.selector import (
    SelectorConfig,
    behavior_params,
    make_mbmarl,
    mbmarl_controller,
)
from mbmarl.behaviors import behavior_action_distributions, load_behaviors, save_behaviors
from mbmarl.data import save_dataset
from mbmarl.envs.registry import env_spec, make_env
from mbmarl.errors import MbmarlError, require
from mbmarl.folders import atomic_folder, write_json
from mbmarl.metrics import episode_metrics, mean_ci, to_records
from mbmarl.offline import OfflineConfig, train_offline
from mbmarl.rollout import run_seed_trials
from mbmarl.train_seeds import stack, train_seeds, unstack
from mbmarl.treeio import load_trees, save_trees

ALGORITHMS = ("mbmarl", "bcq", "maac", "reinforce", "gradient")
LEARNERS = ("mbmarl", "maac", "reinforce")


@dataclass(frozen=True)
class RunConfig:
    name: str = "default"
    env: str = "plume"
    field: str | None = None
    agents: int = 4
    max_steps: int = 1000
    seeds: int = 3
    seed: int = 0
    online_episodes: int = 100
    eval_trials: int = 100
    final_fraction: float = 0.2  # "final average reward": mean over the last 20 % of episodes
    chunk: int = 10
    algorithms: tuple[str, ...] = ALGORITHMS
    collect: DQNConfig = dc_field(default_factory=lambda: DQNConfig(episodes=100))
    offline: OfflineConfig = dc_field(default_factory=OfflineConfig)
    selector: SelectorConfig = dc_field(default_factory=SelectorConfig)
    maac: maac.MAACConfig = dc_field(default_factory=maac.MAACConfig)
    reinforce: reinforce.ReinforceConfig = dc_field(default_factory=reinforce.ReinforceConfig)

    def validate(self):
        bad = [a for a in self.algorithms if a not in ALGORITHMS]
        if bad:
            raise MbmarlError(f"unknown algorithm(s) {bad} (choose from {', '.join(ALGORITHMS)})")
        checks = {
            "seeds": self.seeds >= 1,
            "online_episodes": self.online_episodes >= 1,
            "eval_trials": self.eval_trials >= 1,
            "chunk": self.chunk >= 1,
            "agents": self.agents >= 1,
            "max_steps": self.max_steps >= 1,
            "final_fraction": 0 < self.final_fraction <= 1,
        }
        require(checks, "run")
        if self.name in ("", ".", "..") or "/" in self.name:
            raise MbmarlError(f"run name {self.name!r} must be a plain folder name")
        self.collect.validate()
        self.offline.validate()
        self.selector.validate()
        self.maac.validate()
        self.reinforce.validate()

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seed, self.seed + self.seeds))


def run(cfg: RunConfig, runs_dir="runs", overwrite=False, log=print) -> dict:
    """Run the whole job; returns the summary (also written to the run folder)."""
    cfg.validate()
    out = Path(runs_dir) / cfg.name
    if out.exists() and not overwrite:
        raise MbmarlError(f"{out}: run folder exists (choose another --name or --overwrite)")
    with atomic_folder(out, overwrite=True) as tmp:
        summary = _run(cfg, tmp, log)
    summary["run_dir"] = str(out)
    return summary


def _run(cfg: RunConfig, folder: Path, log) -> dict:
    t_start = time.perf_counter()
    spec = env_spec(cfg.env, cfg.field, cfg.agents, cfg.max_steps)
    env = make_env(spec)
    params = env.default_params()
    write_json(folder / "config.json", {"run": dataclasses.asdict(cfg), "env_spec": spec})
    seeds = cfg.seed_list
    algos = [a for a in ALGORITHMS if a in cfg.algorithms]
    needs_behaviors = {"mbmarl", "bcq"} & set(algos)

    behavior_sets, collection_curves = [], []
    for s in seeds if needs_behaviors else []:
        t0 = time.perf_counter()
        ds, _ = collect(
            env,
            dataclasses.replace(cfg.collect, seed=s),
            env_spec=spec,
            progress=_chunk_log(log, f"seed {s}: collect"),
        )
        save_dataset(ds, folder / f"seed_{s}" / "dataset")
        collection_curves.append(ds["episode_avg_reward"])
        bs = train_offline(
            ds,
            env,
            dataclasses.replace(cfg.offline, seed=s),
            provenance={"dataset": f"seed_{s}/dataset", "env_spec": spec},
        )
        bs.info["env_spec"] = spec
        save_behaviors(bs, folder / f"seed_{s}" / "behaviors")
        behavior_sets.append(bs)
        log(
            f"seed {s}: {len(ds)} transitions, {bs.n} behaviors (mean pairwise KL "
            f"{bs.info['mean_pairwise_kl']:.3g}), plain BCQ return {bs.info['bcq_return']:.1f} "
            f"vs collection {bs.info['collection_return']:.1f} "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    online, trained = {}, {}
    n_ep = cfg.online_episodes
    if "mbmarl" in algos:
        beh = stack([behavior_params(b) for b in behavior_sets])
        init, run_chunk = make_mbmarl(
            env, params, behavior_sets[0].n, behavior_sets[0].tau, cfg.selector
        )
        trained["mbmarl"], online["mbmarl"] = _train(
            log, "mbmarl", init, run_chunk, seeds, n_ep, cfg.chunk, beh
        )
    if "maac" in algos:
        init, run_chunk = maac.make_maac(env, params, cfg.maac, cfg.selector.comm_loss)
        trained["maac"], online["maac"] = _train(
            log, "maac", init, run_chunk, seeds, n_ep, cfg.chunk
        )
    if "reinforce" in algos:
        init, run_chunk = reinforce.make_reinforce(env, params, cfg.reinforce)
        trained["reinforce"], online["reinforce"] = _train(
            log, "reinforce", init, run_chunk, seeds, n_ep, cfg.chunk
        )
    for i, s in enumerate(seeds):
        trees = {}
        if "mbmarl" in trained:
            trees["selectors"] = unstack(trained["mbmarl"].sel.params, i)
        if "maac" in trained:
            trees["maac"] = unstack(trained["maac"].actor, i)
        if "reinforce" in trained:
            trees["reinforce"] = unstack(trained["reinforce"].params, i)
        if trees:
            (folder / f"seed_{s}").mkdir(parents=True, exist_ok=True)
            save_trees(folder / f"seed_{s}" / "params.npz", **trees)

    controllers = load_controllers(folder, cfg, env)
    for algo in ("bcq", "gradient"):
        if algo in algos:
            t0 = time.perf_counter()
            online[algo] = seed_episode_metrics(env, params, controllers[algo], seeds, n_ep, 1)
            log(f"{algo}: {n_ep} episodes x {len(seeds)} seeds ({time.perf_counter() - t0:.0f} s)")

    evaluation = evaluate_controllers(env, params, controllers, seeds, cfg.eval_trials, log)
    _write_metrics(folder, online, seeds)
    write_json(folder / "metrics" / "eval.json", evaluation)
    summary = summarize_run(cfg, online, evaluation)
    summary["seconds"] = time.perf_counter() - t_start
    summary["collection_avg_reward"] = (
        float(np.mean([c.mean() for c in collection_curves])) if collection_curves else None
    )
    write_json(folder / "summary.json", summary)
    _figures(folder, online, collection_curves, behavior_sets, env, cfg)
    return summary


def _chunk_log(log, label):
    def progress(done, total, s):
        log(f"{label} {done}/{total}, mean return {float(np.mean(s['returns'])):.1f}")

    return progress


def _train(log, name, init, run_chunk, seeds, episodes, chunk, extra=None):
    t0 = time.perf_counter()

    def progress(done, total):
        log(
            f"{name}: online episode {done}/{total} x {len(seeds)} seeds "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    return train_seeds(init, run_chunk, seeds, episodes, chunk, extra, progress)


def seed_episode_metrics(env, params, controller, seeds, episodes, offset=0) -> dict:
    """Per-episode metrics ``[K, episodes, ...]`` of a (factory, stacked trees) controller."""
    factory, trees = controller
    keys = jax.numpy.stack(
        [jax.random.fold_in(jax.random.PRNGKey(int(s)), 1000 + offset) for s in seeds]
    )
    res = run_seed_trials(env, params, factory, trees, keys, int(episodes), int(env.max_steps))
    return jax.device_get(jax.vmap(jax.vmap(episode_metrics))(res.returns, res))


class _Factory:
    """A hashable controller factory (jit caches on it): builds one seed's controller."""

    def __init__(self, algo: str, tau: float = 0.0, selector=None, num_actions: int = 0):
        self.algo, self.tau, self.selector, self.num_actions = algo, tau, selector, num_actions

    def __call__(self, tree):
        if self.algo == "mbmarl":
            return mbmarl_controller(
                tree["sel"], {"q": tree["q"], "g": tree["g"]}, self.tau, self.selector
            )
        if self.algo == "bcq":
            return greedy_controller(tree["q"], tree["g"], self.tau)
        if self.algo == "maac":
            return maac.controller(tree)
        if self.algo == "reinforce":
            return reinforce.controller(tree)
        return gradient_ascent(self.num_actions)

    def _key(self):
        return (self.algo, self.tau, self.selector, self.num_actions)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, _Factory) and self._key() == other._key()


def load_controllers(folder: Path, cfg: RunConfig, env) -> dict:
    """``{algo: (factory, trees stacked over seeds)}`` from the run folder's files."""
    algos = [a for a in ALGORITHMS if a in cfg.algorithms]
    if "gradient" in algos and env.obs_dim != 4:
        raise MbmarlError("gradient ascent needs a concentration reading (plume envs)")
    names = {"mbmarl": "selectors", "maac": "maac", "reinforce": "reinforce"}
    learned = [a for a in LEARNERS if a in algos]
    per_seed = {a: [] for a in algos}
    tau = 0.0
    for s in cfg.seed_list:
        seed_dir = Path(folder) / f"seed_{s}"
        trees = dict(
            zip(
                learned,
                load_trees(seed_dir / "params.npz", *[names[a] for a in learned]),
                strict=True,
            )
        )
        if {"mbmarl", "bcq"} & set(algos):
            bs = load_behaviors(seed_dir / "behaviors")
            tau = bs.tau
        if "mbmarl" in algos:
            per_seed["mbmarl"].append({"sel": trees["mbmarl"], "q": bs.q, "g": bs.g})
        if "bcq" in algos:
            per_seed["bcq"].append({"q": bs.bcq, "g": bs.g})
        for a in ("maac", "reinforce"):
            if a in algos:
                per_seed[a].append(trees[a])
        if "gradient" in algos:
            per_seed["gradient"].append(jax.numpy.zeros(()))
    return {a: (_Factory(a, tau, cfg.selector, env.num_actions), stack(per_seed[a])) for a in algos}


def evaluate_controllers(env, params, controllers, seeds, trials, log=print) -> dict:
    """Greedy evaluation: ``trials`` episodes per algorithm and seed."""
    out = {}
    for algo, ctl in controllers.items():
        m = seed_episode_metrics(env, params, ctl, seeds, trials, offset=2)
        rows = []
        for i, s in enumerate(seeds):
            found = m["steps_to_find"][i][m["success_any"][i]]
            rows.append(
                {
                    "seed": s,
                    "trials": trials,
                    "successes": int(m["success_any"][i].sum()),
                    "success_rate": float(m["success_any"][i].mean()),
                    "agent_success_rate": float(np.mean(m["success"][i])),
                    "mean_steps": float(found.mean()) if len(found) else None,
                    "avg_reward": float(np.mean(m["avg_reward"][i])),
                }
            )
        out[algo] = rows
        log(f"evaluate {algo}: success " + ", ".join(f"{x['successes']}/{trials}" for x in rows))
    return out


def summarize_run(cfg: RunConfig, online: dict, evaluation: dict) -> dict:
    """Mean and 95 % CI over seeds of each algorithm's final reward and evaluation."""
    table = {}
    for algo in [a for a in ALGORITHMS if a in evaluation]:
        row = {}
        if algo in online:
            r = online[algo]["avg_reward"]  # [K, E]
            last = max(1, int(round(cfg.final_fraction * r.shape[1])))
            per_seed = r[:, -last:].mean(axis=1)
            m, h = mean_ci(per_seed)
            row["final_avg_reward"] = {
                "mean": float(m),
                "ci95": float(h),
                "per_seed": per_seed.tolist(),
            }
            m, h = mean_ci(online[algo]["success_any"].mean(axis=1))
            row["online_success_rate"] = {"mean": float(m), "ci95": float(h)}
        ev = evaluation[algo]
        for key in ("success_rate", "mean_steps", "agent_success_rate"):
            vals = np.array([np.nan if e[key] is None else e[key] for e in ev], float)
            m, h = mean_ci(vals)
            row[key] = {
                "mean": None if np.isnan(m) else float(m),
                "ci95": None if np.isnan(h) else float(h),
                "per_seed": [None if np.isnan(v) else float(v) for v in vals],
            }
        table[algo] = row
    return {
        "algorithms": table,
        "seeds": cfg.seed_list,
        "online_episodes": cfg.online_episodes,
        "eval_trials": cfg.eval_trials,
        "agents": cfg.agents,
        "comm_loss": cfg.selector.comm_loss,
        "switch_interval": cfg.selector.switch_interval,
        "behaviors": cfg.offline.behaviors,
    }


def _write_metrics(folder: Path, online: dict, seeds) -> None:
    (folder / "metrics").mkdir(parents=True, exist_ok=True)
    rows = []
    for algo, m in online.items():
        for i, s in enumerate(seeds):
            rows += to_records({k: v[i] for k, v in m.items() if k != "epsilon"}, s, algo)
    with open(folder / "metrics" / "online.jsonl", "w") as fh:
        for row in rows:
            fh.write(json.dumps(row) + "\n")
    keys = [
        "algo",
        "seed",
        "episode",
        "avg_reward",
        "success_any",
        "steps_to_find",
        "episode_length",
    ]
    with open(folder / "metrics" / "online.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys + ["success_per_agent"])
        for row in rows:
            w.writerow([row[k] for k in keys] + [";".join(str(int(x)) for x in row["success"])])


def _figures(folder, online, collection_curves, behavior_sets, env, cfg) -> None:
    from mbmarl.plots import plot_action_distributions, plot_curves

    fig = folder / "figures"
    curves = {a: m["avg_reward"] for a, m in online.items()}
    plot_curves(
        curves,
        fig / "online_avg_reward.png",
        ylabel="average reward per agent per step",
        title=f"online training, {cfg.agents} agents, p = {cfg.selector.comm_loss}, "
        f"interval {cfg.selector.switch_interval} (mean, 95 % CI over "
        f"{cfg.seeds} seeds)",
    )
    success = {a: m["success_any"].astype(float) for a, m in online.items()}
    plot_curves(
        success,
        fig / "online_success.png",
        ylabel="source found (any agent)",
        title="online training: success per episode (mean, 95 % CI)",
    )
    if collection_curves and "mbmarl" in online:
        n = min(len(c) for c in collection_curves)
        plot_curves(
            {
                "data collection (DQN)": np.stack([c[:n] for c in collection_curves]),
                "mbmarl (online)": online["mbmarl"]["avg_reward"],
            },
            fig / "fig4b_collection_vs_mbmarl.png",
            ylabel="average reward per agent per step",
            title="Fig. 4(b): data-collection policy vs MBMARL",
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
