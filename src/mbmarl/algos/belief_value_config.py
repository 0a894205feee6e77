"""What the belief-value searcher (:mod:`mbmarl.algos.belief_value`) is given: its config
section, in a module that imports nothing heavy, so the command line shows its options without
JAX. The training fields follow OTTO's ``learn.py`` (Loisy & Eloy 2022), sized for this CPU."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.support.errors import require
from mbmarl.support.names import BELIEF_VALUE

BEFORE_HIT = ("value", "space-aware")  # the moves before_hit and after_found may take


@dataclass(frozen=True)
class BeliefValueConfig:
    model: str = ""  # the trained value network (.npz, written by belief_value.save_model)
    # how an agent moves until a record of at least one hit has reached it (its own or a
    # teammate's): "value", the network from the first step (OTTO's policy); "space-aware",
    # space-aware infotaxis on the same belief (ours: the network was trained on OTTO's
    # protocol, whose first hit is at least 1; a teammate whose first reading is 0 holds a
    # belief it never met, and in 4-agent worlds half of those agents ended stuck)
    before_hit: str = "value"
    # once a record of the source found has reached it (the belief on one cell): "value", the
    # network; "space-aware", space-aware infotaxis, which walks there (ours: the network never
    # met such a belief away from the source; in 4-agent worlds at p 0.5 every failure came
    # after a teammate had found the source)
    after_found: str = "value"
    hidden: tuple[int, ...] = (256, 256, 256)  # OTTO: 3 hidden layers (its 2-D zoo: 512)
    lr: float = 1e-3  # Adam (OTTO's LEARNING_RATE)
    batch_size: int = 64  # beliefs per gradient step (OTTO's BATCH_SIZE)
    gd_steps: int = 4  # gradient steps per iteration (OTTO: 12)
    lanes: int = 64  # searches run side by side, one step each per iteration
    # of them, those that run OTTO's evaluation protocol, as OTTO's learn.py trains: no source
    # drawn, hits from the belief's prediction, a miss goes on until P(not found) < 1e-6 (the
    # others, at least one, draw a source and end on it); 0 in the first training run
    protocol_lanes: int = 0
    init_model: str = ""  # start from this trained network (.npz) instead of a random one
    buffer_size: int = 50_000  # beliefs kept (each with its agent's cell)
    learning_starts: int = 2_000  # beliefs collected before the first gradient step
    target_every: int = 1  # iterations between loads of the target network (OTTO: 1)
    eps_start: float = 1.0  # exploration: a random move with probability eps (OTTO's E_GREEDY_0)
    eps_end: float = 0.1  # its floor (OTTO's E_GREEDY_FLOOR)
    eps_decay: float = 1_000.0  # its e-folding time in iterations (OTTO's E_GREEDY_DECAY)
    episode_limit: int = 400  # a training search is restarted after this many steps
    symmetry: bool = True  # each training input under a random rotation / mirror of the grid
    input_gain: float = 1.0  # the egocentric belief is multiplied by it before the network
    iterations: int = 10_000  # training iterations
    eval_every: int = 250  # iterations between evaluations on the fixed worlds
    eval_episodes: int = 200  # OTTO-protocol episodes of each evaluation (fixed keys)

    def validate(self):
        checks = {
            "hidden": len(self.hidden) >= 1 and all(isinstance(h, int) and 1 <= h <= 8192
                                                    for h in self.hidden),
            "lr": 0 < self.lr < 1,
            "batch_size": 1 <= self.batch_size <= 65_536,
            "gd_steps": 0 <= self.gd_steps <= 1_000,
            "lanes": 1 <= self.lanes <= 65_536,
            "protocol_lanes": isinstance(self.protocol_lanes, int)
            and 0 <= self.protocol_lanes < self.lanes,
            "init_model": isinstance(self.init_model, str),
            "buffer_size": self.buffer_size >= max(self.batch_size, self.lanes),
            "learning_starts": 0 <= self.learning_starts <= self.buffer_size,
            "target_every": self.target_every >= 1,
            "eps_start": 0 <= self.eps_start <= 1,
            "eps_end": 0 <= self.eps_end <= 1,
            "eps_decay": self.eps_decay > 0,
            "episode_limit": self.episode_limit >= 1,
            "symmetry": isinstance(self.symmetry, bool),
            "input_gain": self.input_gain > 0,
            "iterations": self.iterations >= 1,
            "eval_every": self.eval_every >= 1,
            "eval_episodes": self.eval_episodes >= 1,
            "model": isinstance(self.model, str),
            "before_hit": self.before_hit in BEFORE_HIT,
            "after_found": self.after_found in BEFORE_HIT,
        }
        require(checks, BELIEF_VALUE, obj=self)
