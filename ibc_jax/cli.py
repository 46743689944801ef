"""Running absl scripts: a user error is one line on stderr and exit code 2, not a traceback."""

from __future__ import annotations

import sys
from collections.abc import Callable

from absl import app

from ibc_jax.errors import UserError

EXIT_USER_ERROR = 2


def guarded(main: Callable) -> Callable:
    """`main` with each `UserError` printed as `error: <message>` and `SystemExit(2)`."""

    def wrapped(argv):
        try:
            return main(argv)
        except UserError as e:
            print(f"error: {e}", file=sys.stderr, flush=True)
            sys.exit(EXIT_USER_ERROR)

    wrapped.__name__ = getattr(main, "__name__", "main")
    wrapped.__doc__ = main.__doc__
    return wrapped


def run(main: Callable) -> None:
    """`absl.app.run(main)`, with user errors reported as one line (see `guarded`)."""
    app.run(guarded(main))
