"""What every command shares: output (one JSON object with ``--json``, tables otherwise),
logging to stderr, options generated from config dataclasses, environment options.

Building the parser imports nothing heavy (no JAX, no numpy): the options' choices and defaults
come from light modules (:mod:`mbmarl.support.names`, :mod:`mbmarl.settings.defaults`, the config
sections' own modules), and each command imports the library it runs when it runs."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing

from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support import interrupts
from mbmarl.support.errors import InputError
from mbmarl.support.names import ENV_NAMES


def emit(args, payload: dict, human) -> None:
    if getattr(args, "json", False):
        from mbmarl.artifacts.folders import dumps

        print(dumps(payload))
    else:
        human(payload)


class ScriptParser(argparse.ArgumentParser):
    """An argument parser whose errors are one ``mbmarl: error:`` line naming the command and
    exit code 2, without argparse's usage block (``--help`` still prints it): the ``mbmarl``
    command and its subcommands, and the scripts in ``benchmarks/``."""

    def error(self, message):
        print(f"mbmarl: error: {self.prog}: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def run_script(args, compute, human) -> int:
    """The end of a benchmark script: ``compute()``, then :func:`emit`; an
    :class:`InputError` is one line on stderr and exit code 2."""
    try:
        out = compute()
    except InputError as exc:
        print(f"mbmarl: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    emit(args, out, human)
    return 0


def log(msg: str) -> None:
    interrupts.check()  # a progress line is a safe point to deliver a swallowed interrupt
    print(msg, file=sys.stderr, flush=True)


def console():
    """rich's console, at the terminal's width, or wide enough for any of our tables when
    stdout is a file or a pipe (rich would otherwise cut them at 80 columns)."""
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=240)


JSON_HELP = "print one JSON object on stdout (progress on stderr)"


def table(title: str, rows: list[tuple[str, object]]) -> None:
    from rich.table import Table

    t = Table(title=title)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for k, v in rows:
        t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    console().print(t)


def dataclass_args(p: argparse.ArgumentParser, cls, title: str, skip=()) -> None:
    """One option per field of a config dataclass, defaults from the dataclass, each option's
    help its default (and the field's ``help`` metadata where it has one)."""
    g = p.add_argument_group(title)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or dataclasses.is_dataclass(hints[f.name]):
            continue
        default = f.default
        flag = "--" + f.name.replace("_", "-")
        shown = " ".join(map(str, default)) if isinstance(default, tuple) else default
        about = f.metadata.get("help")
        text = f"{about} (default {shown})" if about else f"default {shown}"
        if isinstance(default, bool):
            g.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                           help=text)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else float
            nargs = "+" if kind is int else len(default)
            g.add_argument(flag, type=kind, nargs=nargs, default=default, metavar="V",
                           help=text)
        elif default is None:
            g.add_argument(flag, type=int, default=None, help=text)
        else:
            g.add_argument(flag, type=type(default), default=default, help=text)


def dataclass_from_args(cls, args, **extra):
    kw = {}
    for f in dataclasses.fields(cls):
        if hasattr(args, f.name) and f.name not in extra:
            v = getattr(args, f.name)
            kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw, **extra)


def env_args(p, agents: int | None = None) -> None:
    p.add_argument("--env", default="plume", choices=ENV_NAMES, help="the world (default plume)")
    p.add_argument("--field", help="field file (.csv, .npz, .nc); default: built-in plume")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS,
                   help=f"steps per episode (default {MAX_STEPS})")
    p.add_argument("--step-size", type=float, default=None, help="default: field spacing")
    p.add_argument("--detection-range", type=float, default=None, help="default: 2 x field spacing")
    p.add_argument("--wall", default=None, help="a move out of the box: clip (the paper's "
                   "reading, default) puts the agent on the wall, stay keeps it where it was")
    p.add_argument("--split", default=None,
                   help="--env plume-family: the family's split, train (default) or heldout")
    p.add_argument("--lambda-over-dx", type=float, default=None, dest="lambda_over_dx",
                   help="--env source-tracking*: OTTO's dimensionless dispersion length "
                        "(default 2, OTTO's)")
    p.add_argument("--R-dt", type=float, default=None, dest="R_dt",
                   help="--env source-tracking*: OTTO's dimensionless source rate (default 2)")
    if agents is not None:
        p.add_argument("--agents", type=int, default=agents,
                       help=f"number of agents (default {agents})")


def env_from_args(args):
    from mbmarl.envs.registry import env_spec, make_env

    return make_env(
        env_spec(
            args.env, args.field, args.agents, args.max_steps, args.step_size,
            args.detection_range, wall=args.wall, split=args.split,
            lambda_over_dx=args.lambda_over_dx, R_dt=args.R_dt,
        )
    )


def check_out_free(out) -> None:
    from mbmarl.artifacts.folders import check_folder_out

    check_folder_out(out)


def env_from_meta(meta: dict, what: str):
    from mbmarl.envs.registry import make_env

    spec = meta.get("env_spec")
    if not spec:
        raise InputError(f"{what} records no environment spec; it was not made by mbmarl collect")
    return make_env(spec)
