"""The loop a robot runs: one agent of an exported bundle, in plain Python and numpy.

    mbmarl export onnx runs/NAME --out bundle/     # or: mbmarl export searcher infotaxis ...
    python examples/robot_loop.py bundle/ --field leak.csv --steps 200

Each step the robot moves by its last action, reads its sensor, takes whatever messages
arrived over the link (a lost one is simply absent) and decides. The sensor and the other
robots are simulated here from a field file; on a robot they are the hardware and the radio.
Only the numpy runtimes run on the robot (``mbmarl.deploy.runtime`` for an MBMARL bundle,
``mbmarl.deploy.policy_bundle`` for a policy bundle: a searcher with memory, infotaxis,
gradient ascent; no JAX). An MBMARL agent starts from every robot's launch state; a policy
bundle's agent from its own, the others' arriving as messages.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbmarl.deploy.bundle_files import read_meta
from mbmarl.deploy.policy_bundle import FORMAT as POLICY
from mbmarl.deploy.policy_bundle import PolicyBundle
from mbmarl.deploy.runtime import Agent, Bundle


def simulated_world(field_path, n: int):
    """A sensor for each of ``n`` robots on a field file (``None``: the built-in one):
    positions on its points, moves of one spacing along the environment's actions (+x, -x,
    +y, -y, +z, -z over the axes the field extends along)."""
    from mbmarl.fields import resolve_field

    fld = resolve_field(field_path)
    rng = np.random.default_rng(0)
    at = fld.points[rng.choice(fld.n, n, replace=False)].copy()
    axes = np.eye(3)[list(fld.active_axes)]
    moves = np.repeat(axes, 2, 0) * np.tile([1.0, -1.0], len(axes))[:, None]

    def read(i):
        """Robot i's state: its position from the box's lower corner and its reading."""
        j = fld.tree.query(at[i])[1]
        return np.append(fld.points[j] - fld.lower, fld.conc[j])

    def move(i, action):
        at[i] = np.clip(at[i] + fld.spacing * moves[action], fld.lower, fld.upper)

    return read, move, fld


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle")
    ap.add_argument("--field", help="the field to simulate (default: the bundle's own)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--loss", type=float, default=0.5, help="message loss of the radio")
    args = ap.parse_args(argv)
    policy = read_meta(Path(args.bundle) / "bundle.json").get("format") == POLICY
    bundle = (PolicyBundle if policy else Bundle).load(args.bundle)
    n = bundle.num_agents
    read, move, fld = simulated_world(args.field or bundle.meta["env_spec"].get("field"), n)
    robots = [bundle.agent(i) if policy else Agent(bundle, index=i) for i in range(n)]
    launch = np.stack([read(i) for i in range(n)])
    rng = np.random.default_rng(1)
    if policy:  # the others' launch states arrive as messages (each may be lost)
        for i, robot in enumerate(robots):
            for j in range(n):
                if j != i and rng.random() >= args.loss:
                    robot.receive(j, launch[j])
        actions = [r.start(launch[i]) for i, r in enumerate(robots)]
    else:
        actions = [r.start(launch) for r in robots]
    for step in range(args.steps):
        for i in range(n):
            move(i, actions[i])
        states = [read(i) for i in range(n)]
        for i, robot in enumerate(robots):
            for j in range(n):  # the radio: each message lost with probability --loss
                if j != i and rng.random() >= args.loss:
                    robot.receive(j, states[j])
            actions[i] = robot.decide(states[i])
        best = max(states, key=lambda s: s[-1])
        if step % 50 == 0 or step == args.steps - 1:
            print(f"step {step}: highest reading {best[-1]:.3g} at {np.round(best[:3], 1)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
