"""One exception type for every problem a user can fix (bad file, impossible parameter).

The CLI turns it into a single line on stderr and exit code 2; library users catch it.
"""


class MbmarlError(Exception):
    """A problem with the user's input, reported as one line without a traceback."""


class FieldError(MbmarlError):
    """A field file or field array that cannot be used."""


def require(checks: dict, what: str, hint: str = "") -> None:
    """Raise one :class:`MbmarlError` naming every parameter whose check is False."""
    bad = [name for name, ok in checks.items() if not ok]
    if bad:
        raise MbmarlError(f"impossible {what} parameter(s): {', '.join(bad)}{hint}")
