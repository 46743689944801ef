"""User errors: bad files, flags or config values, told apart from programming errors.

Every error a user can cause and fix (a malformed table, a missing shard, an unreadable
checkpoint, a config value out of range) is a `UserError`; its message names the file, field or
value. Scripts run through `ibc_jax.cli.run`, which prints a `UserError` as one line and exits
non-zero, while any other exception keeps its traceback.
"""

from __future__ import annotations


class UserError(ValueError):
    """An error in what the user gave (file, flag, config value); the message says which."""
