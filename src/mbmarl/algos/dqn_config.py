"""What the collection DQN (phase 1, :mod:`mbmarl.algos.dqn`) is given: its config section,
in a module that imports nothing heavy, so the command line shows its options without JAX."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.support.errors import require

# ``mbmarl collect``'s episodes: a data set on its own, worth collecting well. ``mbmarl run``
# collects fewer (its own named default, mbmarl.pipeline.run_config.RUN_COLLECT_EPISODES): the
# first run's sizes, a table in minutes
COLLECT_EPISODES = 200


@dataclass(frozen=True)
class DQNConfig:
    episodes: int = COLLECT_EPISODES
    policy: str = "dqn"  # or "random"
    hidden: tuple[int, ...] = (256,)
    lr: float = 1e-3
    gamma: float = 0.99
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_frac: float = 0.5
    buffer_size: int = 100_000
    batch_size: int = 64
    learning_starts: int = 1_000
    target_every: int = 100
    chunk: int = 10  # episodes per compiled call

    def validate(self):
        checks = {
            "episodes": self.episodes >= 1,
            "policy": self.policy in ("dqn", "random"),
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "eps_start": 0 <= self.eps_start <= 1,
            "eps_end": 0 <= self.eps_end <= 1,
            "eps_decay_frac": 0 < self.eps_decay_frac <= 1,
            "batch_size": self.batch_size >= 1,
            "buffer_size": self.buffer_size >= self.batch_size,
            "learning_starts": self.learning_starts >= 0,
            "target_every": self.target_every >= 1,
            "chunk": self.chunk >= 1,
            "hidden": len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
        }
        require(checks, "collection", obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), "the collection DQN (hidden, buffer_size, batch_size)")

    def memory_bytes(self, obs_dim=None, num_actions=None, **_) -> float:
        """The Q-network (with its target and Adam states), one update's activations and the
        replay buffer (the collected rows: :func:`mbmarl.settings.limits.rows_bytes`)."""
        from mbmarl.settings import limits

        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        sizes = [d, *self.hidden, a]
        return (limits.mlp_bytes(sizes) + limits.batch_bytes(self.batch_size, sizes)
                + limits.buffer_bytes(self.buffer_size, 2 * d + 3))
