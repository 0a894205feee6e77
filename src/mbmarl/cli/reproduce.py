"""``mbmarl reproduce``: the paper's experiments, claims and verdicts (:mod:`mbmarl.reproduce`)."""

from __future__ import annotations

from mbmarl.cli.common import JSON_HELP, emit, log
from mbmarl.support.errors import InputError


def cmd_reproduce(args) -> int:
    from mbmarl.reproduce.budget import check_budgets
    from mbmarl.reproduce.runner import reproduce

    only = None  # every experiment; an empty selection (``--only ,``) is refused, not that
    if args.only is not None:
        only = [x.strip() for x in args.only.split(",") if x.strip()]
    budgets = None
    if args.budgets is not None:
        try:
            budgets = [int(x) for x in args.budgets.split(",") if x.strip()]
        except ValueError:
            raise InputError(f"--budgets {args.budgets!r}: give comma-separated whole "
                              "numbers of online episodes (60,250,500)") from None
        budgets = check_budgets(budgets)
    out = reproduce(args.scale, only, args.seeds, args.out, args.backend, args.address, log,
                    args.study, args.first_seed, budgets, args.report_only)

    def human(s):
        print(f"report: {s['out']}/report.md ({s['cells']} cells)")
        for c in s.get("claims", []):
            print(f"  {c['id']}: {c['verdict']}")
        for q in s.get("answers", []):
            print(f"  {q}")

    emit(args, out, human)
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("reproduce", help="every figure and table of the paper, with CIs")
    p.add_argument("--scale", default="smoke", help="smoke | quick | paper")
    p.add_argument("--study", default="paper",
                   help="paper (its figures and claims) | science (our ablations: selector, "
                   "filter, noise, data, epochs; 10 seeds at quick) | budget (the paper's "
                   "training budget, results/budget/PLAN.md) | generalist "
                   "(results/generalist/PLAN.md) | any-field (the searcher for readings in "
                   "any unit, results/any-field/PLAN.md) | paper-budget (the whole pipeline at "
                   "the paper's budget, results/paper-budget/PLAN.md) | strong-behaviors (MBMARL "
                   "over strong candidates, results/strong-behaviors/PLAN.md) | "
                   "before-detection (the searcher casting before its first detection, "
                   "results/before-detection/PLAN.md)")
    p.add_argument("--only", help="comma-separated experiment ids (fig5,fig6,...)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per cell (scale's default)")
    p.add_argument("--first-seed", type=int, default=None,
                   help="the first seed (default 0; the budget study's 100, after every seed "
                   "an earlier study used)")
    p.add_argument("--budgets", default=None,
                   help="--study budget: online episodes at which MBMARL is evaluated "
                   "(default 60,250,500,1000,2000 at quick and paper)")
    p.add_argument("--report-only", action="store_true",
                   help="--study budget: run no cell, report on the cells finished so far")
    p.add_argument("--out", default=None,
                   help="output folder (default results/<scale>, results/science-<scale>)")
    p.add_argument("--backend", default="local", help="local | ray")
    p.add_argument("--address", default=None, help="Ray cluster address (auto, host:port)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_reproduce)
