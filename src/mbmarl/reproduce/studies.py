"""The studies ``mbmarl reproduce --study NAME`` runs, each one :class:`Study` record: its
experiments (cells at a scale), its seeds, its report. A new study is one module of
experiments, one report writer and one entry in :data:`STUDIES`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from mbmarl.reproduce import (
    any_field,
    any_field_report,
    before_detection,
    before_detection_report,
    budget,
    budget_report,
    experiments,
    generalist,
    generalist_report,
    paper_budget,
    paper_report,
    science,
    science_report,
    strong_behaviors,
    strong_behaviors_report,
)
from mbmarl.reproduce.scales import Scale


@dataclass(frozen=True)
class Study:
    name: str
    experiments: dict  # id -> (title, cells(scale, seeds[, budgets]) -> {condition: [Cell]})
    write_report: Callable  # (experiments, results, scale, out, **kw) -> summary
    seeds: dict | None = None  # scale name -> seeds per cell; None: the scale's own
    first_seed: int = 0
    check_seeds: Callable | None = None  # refuses seeds the study may not use
    takes_budgets: bool = False  # --budgets
    partial_report: bool = False  # --report-only: a report on the cells finished so far
    default_out: str = "results/{study}-{scale}"

    def seed_list(self, scale: Scale, seeds: int | None = None,
                  first: int | None = None) -> list[int]:
        count = seeds if seeds is not None else (
            self.seeds[scale.name] if self.seeds else scale.seeds)
        start = self.first_seed if first is None else first
        out = list(range(start, start + count))
        if self.check_seeds is not None:
            self.check_seeds(out)
        return out

    def plan(self, scale: Scale, only=None, seeds: int | None = None,
             first_seed: int | None = None, budgets=None) -> dict:
        """``{experiment: {condition: [Cell, ...]}}`` for the chosen experiments."""
        seed_list = self.seed_list(scale, seeds, first_seed)
        more = (budgets,) if self.takes_budgets else ()
        return {e: self.experiments[e][1](scale, seed_list, *more)
                for e in (only or self.experiments)}


STUDIES = {
    "paper": Study("paper", experiments.EXPERIMENTS, paper_report.write_report,
                   default_out="results/{scale}"),
    "science": Study("science", science.EXPERIMENTS, science_report.write_report,
                     seeds=science.SEEDS),
    "budget": Study("budget", budget.EXPERIMENTS, budget_report.write_report,
                    seeds=budget.SEEDS, first_seed=budget.FIRST_SEED,
                    check_seeds=budget.check_seeds, takes_budgets=True, partial_report=True),
    "generalist": Study("generalist", generalist.EXPERIMENTS, generalist_report.write_report,
                        seeds=generalist.SEEDS, first_seed=generalist.FIRST_SEED,
                        check_seeds=generalist.check_seeds, partial_report=True,
                        default_out="results/generalist"),
    "before-detection": Study("before-detection", before_detection.EXPERIMENTS,
                              before_detection_report.write_report, seeds=before_detection.SEEDS,
                              first_seed=before_detection.FIRST_SEED,
                              check_seeds=before_detection.check_seeds, partial_report=True,
                              default_out="results/before-detection"),
    "any-field": Study("any-field", any_field.EXPERIMENTS, any_field_report.write_report,
                       seeds=any_field.SEEDS, first_seed=any_field.FIRST_SEED,
                       check_seeds=any_field.check_seeds, partial_report=True,
                       default_out="results/any-field"),
    "paper-budget": Study("paper-budget", paper_budget.EXPERIMENTS, paper_budget.write_report,
                          seeds=paper_budget.SEEDS, first_seed=paper_budget.FIRST_SEED,
                          check_seeds=paper_budget.check_seeds, partial_report=True,
                          default_out="results/paper-budget"),
    "strong-behaviors": Study("strong-behaviors", strong_behaviors.EXPERIMENTS,
                              strong_behaviors_report.write_report,
                              seeds=strong_behaviors.SEEDS,
                              first_seed=strong_behaviors.FIRST_SEED,
                              check_seeds=strong_behaviors.check_seeds, partial_report=True,
                              default_out="results/strong-behaviors"),
}


def plan(scale: Scale, only=None, seeds: int | None = None, study: str = "paper",
         first_seed: int | None = None, budgets=None) -> dict:
    return STUDIES[study].plan(scale, only, seeds, first_seed, budgets)
