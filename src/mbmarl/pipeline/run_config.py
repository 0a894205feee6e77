"""The run config: the job's own options, the phases' sections and one section per registered
algorithm (``[selector]`` for MBMARL, ``[maac]``, ``[reinforce]``, ... as each record names it).

A file (TOML, YAML or JSON) mirrors it: top-level keys are options, sections are nested configs.
The algorithm sections are not fields of :class:`RunConfig` but come from the registry, so a
new algorithm brings its own section without an edit here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from dataclasses import field as dc_field
from types import MappingProxyType
from typing import TYPE_CHECKING

# light modules only (no JAX, no numpy): the command line reads the defaults below while it
# builds its parser; the environments and the algorithms load when a config is built or checked
from mbmarl.algos import registry
from mbmarl.algos.dqn_config import DQNConfig
from mbmarl.core.comm_config import CommConfig
from mbmarl.pipeline.offline_config import OfflineConfig
from mbmarl.settings import config_files as C
from mbmarl.settings import limits
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError, require

if TYPE_CHECKING:
    from mbmarl.envs.registry import EnvSpec

# ``mbmarl run``'s collection episodes: the first run's sizes (ours; the reproduction's quick
# scale), a table in minutes. ``mbmarl collect`` on its own collects COLLECT_EPISODES (200,
# mbmarl.algos.dqn_config), a data set worth keeping
RUN_COLLECT_EPISODES = 60


@dataclass(frozen=True)
class RunConfig:
    name: str = "default"
    env: str = "plume"
    field: str | None = None
    wall: str | None = None  # the plume's rule for a move out of the box; None: the paper's
    split: str | None = None  # --env plume-family: the family's split (None: train)
    agents: int = 4
    max_steps: int = MAX_STEPS
    seeds: int = 3
    seed: int = 0
    # the first run's sizes (ours; the reproduction's quick scale): a table in minutes; the
    # earlier default job (100 / 100 / 100 episodes, five algorithms) is --preset table
    online_episodes: int = 60
    eval_trials: int = 50
    # the protocol's second evaluation: each action uniform with this probability (0: greedy only)
    eval_epsilon: float = 0.05
    # ours: online episodes after which the protocol also evaluates the online learners, at
    # checkpoints of the one run (metrics/milestones.json); the final evaluation is always made
    eval_at: tuple[int, ...] = ()
    final_fraction: float = 0.2  # "final average reward": mean over the last 20 % of episodes
    chunk: int = 10  # online episodes per compiled call
    checkpoint_every: int = 10  # online episodes between checkpoints (rounded up to chunks)
    algorithms: tuple[str, ...] = ()  # empty: every default algorithm the environment serves
    collect: DQNConfig = dc_field(
        default_factory=lambda: DQNConfig(episodes=RUN_COLLECT_EPISODES))
    offline: OfflineConfig = dc_field(default_factory=OfflineConfig)
    comm: CommConfig = dc_field(default_factory=CommConfig)
    sections: MappingProxyType = dc_field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        if self.wall == "clip":  # the paper's rule has one spelling, so one key per setting
            object.__setattr__(self, "wall", None)
        known = registry.sections()
        unknown = sorted(set(self.sections) - set(known))
        if unknown:
            raise InputError(f"unknown config section(s) {unknown}")
        full = {name: self.sections.get(name) or cls() for name, cls in known.items()}
        # a section that refers to others (the selector's candidates) takes the run's
        full = {k: s.with_sections(full) if hasattr(s, "with_sections") else s
                for k, s in full.items()}
        object.__setattr__(self, "sections", MappingProxyType(full))

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        """Build from nested options (a config file, overrides, a saved ``config.json``)."""
        data = dict(data)
        known = registry.sections()
        sections = {}
        for name, section_cls in known.items():
            if name in data:
                value = data.pop(name)
                if not isinstance(value, dict):
                    raise InputError(f"option {name!r} is a section, not a value")
                sections[name] = C.build(section_cls, value, f"{name}.",
                                         hidden=getattr(section_cls, "HIDDEN", ()))
        if "sections" in data:
            raise InputError("unknown option 'sections'")
        return dataclasses.replace(C.build(cls, data, more=known, hidden=("sections",)),
                                   sections=MappingProxyType(sections))

    def to_dict(self) -> dict:
        """The nested form :meth:`from_dict` reads back (sections at the top level)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out.pop("sections")
        for late in ("wall", "split"):  # came after 0.2.0: absent unless set (EnvSpec.to_dict)
            if out[late] is None:
                del out[late]
        out = {
            k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v for k, v in out.items()
        }
        out.update({k: v.to_dict() if hasattr(v, "to_dict") else dataclasses.asdict(v)
                    for k, v in self.sections.items()})
        return out

    def section(self, algo: registry.Algorithm):
        """The config of one algorithm (``None`` for an algorithm without options)."""
        return None if algo.config_section is None else self.sections[algo.config_section]

    def env_spec(self) -> EnvSpec:
        from mbmarl.envs.registry import env_spec

        return env_spec(self.env, self.field, self.agents, self.max_steps, wall=self.wall,
                        split=self.split)

    def chosen(self, log=None) -> list[registry.Algorithm]:
        """The algorithms this run trains and evaluates, checked against the environment."""
        return registry.choose(self.algorithms, self.env_spec().capabilities, log)

    def validate(self):
        checks = {
            "seeds": self.seeds >= 1,
            "seed": 0 <= self.seed and self.seed + self.seeds <= limits.INT_LIMIT,
            "online_episodes": self.online_episodes >= 1,
            "eval_trials": self.eval_trials >= 1,
            "eval_epsilon": 0 <= self.eval_epsilon <= 1,
            "chunk": self.chunk >= 1,
            "checkpoint_every": self.checkpoint_every >= 1,
            "agents": self.agents >= 1,
            "max_steps": self.max_steps >= 1,
            "final_fraction": 0 < self.final_fraction <= 1,
        }
        require(checks, "run", obj=self)
        self._check_eval_at()
        from mbmarl.artifacts.folders import safe_name

        safe_name(self.name, "run name")
        for name in self.algorithms:
            registry.get(name)
        self.collect.validate()
        self.offline.validate()
        self.comm.validate()
        for section in self.sections.values():
            section.validate()
        algos = self.chosen()  # the environment can serve what was asked for
        for a in algos:  # and what their sections name (the selector's candidates)
            check = getattr(self.section(a), "check_world", None)
            if check is not None:
                check(self.env_spec().capabilities)
        need = limits.trials_bytes(
            max(self.eval_trials, self.online_episodes), self.seeds, self.agents
        )
        if any("behaviors" in a.needs for a in algos):
            need += self.seeds * limits.rows_bytes(
                self.collect.episodes, self.max_steps, self.agents
            )
        if any("comm" in a.needs for a in algos):
            need += self.seeds * limits.joint_input_bytes(self.agents)
        # every size knob: networks, replay buffers, pools, for every seed at once
        dims = {"agents": self.agents, "steps": self.max_steps,
                "behaviors": self.offline.behaviors}
        if any("behaviors" in a.needs for a in algos):
            need += self.seeds * self.collect.memory_bytes(**dims)
            need += self.offline.memory_bytes(**dims)
        for name in {a.config_section for a in algos} - {None}:
            estimate = getattr(self.sections.get(name), "memory_bytes", None)
            if estimate is not None:
                need += self.seeds * estimate(**dims)
        limits.check_memory(need, "this run")

    def _check_eval_at(self):
        at = list(self.eval_at)
        if any(not 1 <= e < self.online_episodes for e in at):
            raise InputError(f"eval_at {at}: every value must be between 1 and online_episodes "
                              f"- 1 = {self.online_episodes - 1} (the last is always evaluated)")
        if any(b <= a for a, b in zip(at, at[1:], strict=False)):
            raise InputError(f"eval_at {at} must be increasing")
        if any(e % self.chunk for e in at):
            raise InputError(f"eval_at {at}: every value must be a multiple of chunk "
                              f"{self.chunk} (evaluations happen between compiled chunks)")

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seed, self.seed + self.seeds))


def resolve(preset: str | None = None, config_file=None, values: dict | None = None,
            overrides=()) -> RunConfig:
    """A validated :class:`RunConfig`, each layer over the one before: the ``preset`` (default
    ``paper``), a config file, ``values`` (``{dotted key: value}``, as the command-line flags
    give them) and ``overrides`` (``"key=value"`` texts, as ``--set`` gives them)."""
    from mbmarl.pipeline.presets import preset_values

    data = preset_values(preset or "paper")
    for path, value in _leaves(C.load_config_file(config_file) if config_file else {}):
        C.merge(data, path, value)
    for key, value in (values or {}).items():
        if value is not None:
            C.merge(data, key.split("."), value)
    for text in overrides or ():
        C.merge(data, *C.parse_override(text))
    cfg = RunConfig.from_dict(data)
    cfg.validate()
    return cfg


def _leaves(d: dict, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict):  # a section: its values, one by one (an empty one sets nothing)
            yield from _leaves(v, (*prefix, k))
        else:
            yield [*prefix, k], v
