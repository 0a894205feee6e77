"""What discrete BCQ (phase 2, :mod:`mbmarl.algos.bcq`) is given: its config section, in a
module that imports nothing heavy, so the command line shows its options without JAX."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.support.errors import require


@dataclass(frozen=True)
class BCQConfig:
    hidden: tuple[int, ...] = (256,)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.3
    batch_size: int = 32
    target_every: int = 1000
    target: str = "paper"  # or "double"
    huber: bool = True
    logit_reg: float = 1e-2

    def validate(self):
        checks = {
            "tau": 0.0 <= self.tau <= 1.0,
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "batch_size": self.batch_size >= 1,
            "target_every": self.target_every >= 1,
            "target": self.target in ("paper", "double"),
            "logit_reg": self.logit_reg >= 0,
            "hidden": len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
        }
        require(checks, "BCQ", obj=self)
        from mbmarl.settings.limits import check_memory

        check_memory(self.memory_bytes(), "BCQ (hidden, batch_size)")

    def memory_bytes(self, obs_dim=None, num_actions=None, **_) -> float:
        """Q and G (with targets and Adam states) and one update's activations."""
        from mbmarl.settings import limits

        d, a = obs_dim or limits.OBS_DIM, num_actions or limits.NUM_ACTIONS
        sizes = [d, *self.hidden, a]
        return 2 * (limits.mlp_bytes(sizes) + limits.batch_bytes(self.batch_size, sizes))
