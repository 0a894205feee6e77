"""What phase 2 (:mod:`mbmarl.pipeline.offline`) is given: the ``[offline]`` section, in a
module that imports nothing heavy, so the command line shows its options without JAX."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mbmarl.algos.bcq_config import BCQConfig
from mbmarl.support.errors import require


@dataclass(frozen=True)
class OfflineConfig:
    bcq: BCQConfig = field(default_factory=BCQConfig)
    behaviors: int = 3
    resn_every: int = 2  # e, epochs
    replicas: int = 4  # k, models per R&ESN
    pool_size: int = 12
    noise_scale: float = 1.0
    # ours: instead of noise_scale, the scale at which the copies agree with BCQ's action on
    # this fraction of the test states, found anew at every R&ESN (None: the paper's scale)
    noise_agreement: float | None = None
    eval_episodes: int = 10
    bcq_eval_episodes: int = 100  # plain BCQ's evaluation, compared with the data's policy
    test_states: int = 2000
    temperature: float = 1.0
    # ours, for the ablations (the paper's filter is "paper" scored by "reward"); see
    # mbmarl.algos.behavior_filter
    filter: str = "paper"  # or "top", "diverse-good"
    score: str = "reward"  # or "success"
    filter_margin: float = 0.1  # "diverse-good": kept within this of the best score
    epochs: int | None = None  # BCQ epochs; default: just enough to fill the pool
    # ours: batches per BCQ epoch (None: one pass over the data set, the paper's epoch), so
    # that data sets of any size get the same number of updates
    epoch_batches: int | None = None

    @property
    def pool_epochs(self) -> int:
        """Epochs after which the pool is full (Algorithm 1's break)."""
        return self.resn_every * math.ceil(self.pool_size / max(self.replicas, 1))

    @property
    def total_epochs(self) -> int:
        return self.pool_epochs if self.epochs is None else self.epochs

    def validate(self):
        from mbmarl.algos.behavior_filter import FILTERS, SCORES

        self.bcq.validate()
        checks = {
            "behaviors": self.behaviors >= 1,
            "resn_every": self.resn_every >= 1,
            "replicas": self.replicas >= 1,
            "pool_size": self.pool_size >= self.behaviors,
            "noise_scale": self.noise_scale >= 0,
            "noise_agreement": self.noise_agreement is None or 0 < self.noise_agreement < 1,
            "eval_episodes": self.eval_episodes >= 1,
            "bcq_eval_episodes": self.bcq_eval_episodes >= 1,
            "test_states": self.test_states >= 1,
            "temperature": self.temperature > 0,
            "filter": self.filter in FILTERS,
            "score": self.score in SCORES,
            "filter_margin": self.filter_margin >= 0,
            "epochs": self.epochs is None or self.epochs >= self.pool_epochs,
            "epoch_batches": self.epoch_batches is None or 1 <= self.epoch_batches < 2**24,
        }
        hint = ""
        if not (checks["pool_size"] and checks["epochs"]):
            hint = (
                " (pool size must be at least the number of behaviors; "
                f"epochs at least e x ceil(pool / k) = {self.pool_epochs} to fill the pool)"
            )
        require(checks, "offline", hint, obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), "the offline phase (pool_size, replicas, "
                     "test_states, eval_episodes, bcq)")

    def memory_bytes(self, obs_dim=None, num_actions=None, agents=1, **_) -> float:
        """BCQ's training, the pool of Q-networks, the test states and their action
        distributions, the KL matrix and one model's evaluation episodes at a time."""
        from mbmarl.settings import limits

        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        sizes = [d, *self.bcq.hidden, a]
        pool = self.pool_size + self.replicas
        states = float(self.test_states)
        episodes = max(self.eval_episodes, self.bcq_eval_episodes)
        return (self.bcq.memory_bytes(obs_dim=d, num_actions=a)
                + pool * limits.mlp_bytes(sizes, 1)
                + states * (d + 2 * pool * a) * 4 + limits.batch_bytes(states, sizes)
                + 8.0 * pool * pool + limits.trials_bytes(episodes, 1, agents, d))
