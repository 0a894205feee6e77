"""What a learner and its controller are given at run time besides their compiled config.

One frozen record instead of a string-keyed dict, so a misspelt field is an error where it is
written rather than a ``KeyError`` deep inside a trace. It is a JAX pytree: the pipeline stacks
one per seed (:func:`mbmarl.core.loop.stack`) and vmaps over them, so cells that differ only
here (another message loss, another switch interval) share one compiled program.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax

from mbmarl.core.comm import MESSAGE_LOSS


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class RunInputs:
    """``behaviors``: :meth:`mbmarl.pipeline.behaviors.BehaviorSet.arrays` for an algorithm that
    needs ``"behaviors"``; ``comm_loss``: p, the probability that each directed message is lost,
    for one that needs ``"comm"``; ``settings``: ``{field: value}`` of its record's ``runtime``
    fields. ``None`` (or ``{}``) where the record does not ask for it."""

    behaviors: Any = None
    comm_loss: Any = None
    settings: dict = field(default_factory=dict)

    def loss(self):
        """p as given, the link's default where not (a controller used outside a run)."""
        return MESSAGE_LOSS if self.comm_loss is None else self.comm_loss
