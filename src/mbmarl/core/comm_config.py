"""The lossy link's settings (:mod:`mbmarl.core.comm`): the one default p, the one check of a
loss probability and the ``[comm]`` section, in a module that imports nothing heavy, so the
command line shows them without JAX."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.support.errors import InputError, require

MESSAGE_LOSS = 0.5  # the link's default p (the paper's middle setting); written only here


def check_loss(p, what: str = "comm loss") -> float:
    """``p`` as a float in [0, 1] (NaN and infinities fail the comparison), else one line: the
    one check of a loss probability that every command and runtime makes."""
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 <= p <= 1.0:
        raise InputError(f"{what} must be in [0, 1], got {p}")
    return float(p)


@dataclass(frozen=True)
class CommConfig:
    """The ``[comm]`` section: what every communicating learner and controller is given."""

    loss: float = MESSAGE_LOSS  # p, the probability that each directed message is lost

    def validate(self):
        require({"loss": 0.0 <= self.loss <= 1.0}, "comm", obj=self)
