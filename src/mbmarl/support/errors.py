"""One exception type for every problem a user can fix (bad file, impossible parameter).

The CLI turns it into a single line on stderr and exit code 2; library users catch it.
"""


class InputError(Exception):
    """A problem with the user's input, reported as one line without a traceback."""


class FieldError(InputError):
    """A field file or field array that cannot be used."""


INT_LIMIT = 2**31  # the compiled code counts in int32


def number_checks(obj) -> dict:
    """``{field: ok}`` for every number of a config dataclass: finite, and integers within
    int32 (an ``inf`` learning rate passes ``lr > 0``; a seed of 2**70 overflows)."""
    import dataclasses
    import math

    out = {}
    for f in dataclasses.fields(obj):
        vals = getattr(obj, f.name)
        for v in vals if isinstance(vals, tuple) else (vals,):
            if isinstance(v, bool) or not isinstance(v, int | float):
                continue
            ok = abs(v) < INT_LIMIT if isinstance(v, int) else math.isfinite(v)
            out[f.name] = out.get(f.name, True) and ok
    return out


def require(checks: dict, what: str, hint: str = "", obj=None) -> None:
    """Raise one :class:`InputError` naming every parameter whose check is False; with
    ``obj`` (the config dataclass) every number of it must also be finite and in range."""
    if obj is not None:
        checks = {**checks, **{k: False for k, ok in number_checks(obj).items() if not ok}}
    bad = [name for name, ok in checks.items() if not ok]
    if bad:
        raise InputError(f"impossible {what} parameter(s): {', '.join(bad)}{hint}")
