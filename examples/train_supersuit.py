"""Train one Stable-Baselines3 PPO policy shared by every agent of an mbmarl team, through
PettingZoo and SuperSuit (the ``sb3`` extra: ``pip install "mbmarl[sb3]"``).

    python examples/train_supersuit.py --env grid --agents 2 --steps 20000

SuperSuit turns the PettingZoo team into a vector of single-agent environments (one entry per
agent and copy: parameter sharing, the usual way to train a homogeneous team with SB3).
``black_death_v3`` comes first: an agent that found the source leaves ``env.agents``, and the
vector needs every agent in every step (it reads zeros for the finished ones). Then the shared
policy flies fresh episodes of the PettingZoo team, greedy, and the script prints the share of
agents that found the source (black death hides each agent's ``is_success`` from SB3's own
count, so the episodes are flown here).
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> float:
    import supersuit as ss
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    from mbmarl.adapters.pettingzoo import parallel_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="grid", choices=["grid", "plume"])
    ap.add_argument("--agents", type=int, default=2)
    ap.add_argument("--copies", type=int, default=4, help="teams stepped side by side")
    ap.add_argument("--steps", type=int, default=20_000, help="agent steps to train")
    ap.add_argument("--max-steps", type=int, default=100, help="steps per episode")
    ap.add_argument("--episodes", type=int, default=20, help="greedy episodes to judge it")
    args = ap.parse_args(argv)
    team = ss.black_death_v3(parallel_env(args.env, agents=args.agents,
                                          max_steps=args.max_steps))
    vec = ss.pettingzoo_env_to_vec_env_v1(team)  # one entry per agent
    # num_cpus=0: the copies step in this process (a forked worker cannot run JAX)
    env = VecMonitor(ss.concat_vec_envs_v1(vec, args.copies, num_cpus=0,
                                           base_class="stable_baselines3"))
    set_random_seed(0)  # not PPO(seed=...): SuperSuit's vector has no seed() for SB3 to call
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, device="cpu")
    model.learn(args.steps)
    sb3_envs = env.num_envs
    env.close()
    rate = fly(model, parallel_env(args.env, agents=args.agents, max_steps=args.max_steps),
               args.episodes)
    print(f"PPO shared by {args.agents} agents x {args.copies} teams on {args.env} "
          f"({sb3_envs} SB3 environments, {args.steps} agent steps): {rate:.2f} of the agents "
          f"found the source in {args.episodes} greedy episodes")
    return rate


def fly(model, team, episodes: int) -> float:
    """Per-agent success of ``model`` flying every agent of ``team`` (seeds 1000 on)."""
    found = []
    for e in range(episodes):
        obs, _ = team.reset(seed=1000 + e)
        success = {}
        while team.agents:
            acts = {a: int(model.predict(obs[a], deterministic=True)[0]) for a in team.agents}
            obs, _, term, trunc, infos = team.step(acts)
            success.update({a: infos[a]["is_success"] for a in infos})
        found += [bool(success.get(a, False)) for a in team.possible_agents]
    return float(np.mean(found))


if __name__ == "__main__":
    main()
