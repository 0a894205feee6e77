"""Train Stable-Baselines3's PPO on an mbmarl world: many copies stepped by one vmap of the
JAX step (the ``sb3`` extra: ``pip install "mbmarl[sb3]"``).

    python examples/train_sb3.py --env grid --steps 20000

Prints SB3's success rate (``info["is_success"]``: the agent found the source) over the last
episodes. Record an episode of the result with ``render_mode="rgb_array"`` and gymnasium's
RecordVideo (docs/library.md).
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from mbmarl.adapters.sb3 import SB3VecEnv

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="grid", choices=["grid", "plume", "two-region"])
    ap.add_argument("--copies", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20_000, help="environment steps to train")
    ap.add_argument("--max-steps", type=int, default=100, help="steps per episode")
    args = ap.parse_args(argv)
    env = VecMonitor(SB3VecEnv(args.copies, args.env, max_steps=args.max_steps))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=128, device="cpu", seed=0)
    model.learn(args.steps)
    rate = float(np.mean(model.ep_success_buffer)) if model.ep_success_buffer else 0.0
    print(f"PPO on {args.env}: success rate {rate:.2f} over the last "
          f"{len(model.ep_success_buffer)} episodes")
    return rate


if __name__ == "__main__":
    main()
