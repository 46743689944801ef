"""Reading a user's text file (a table, an estimator's CSV, an RTTM, a spec) as UTF-8, with
errors that name the file and the line.

Every reader of the gaze layer takes its files through here, so a missing file, an unreadable
one and one that is not UTF-8 text read the same everywhere; each raises the reader's own error
class (`GazeTableError`, `EstimatorFileError`, `RTTMError`, `RecordingsError`). A UTF-8 byte-order
mark is dropped (spreadsheets write one).
"""

from __future__ import annotations

from ibc_jax.errors import UserError


def decode_utf8(path: str, raw: bytes, error: type[UserError] = UserError) -> str:
    """`raw` (the bytes of `path`, or its first bytes) as text; `error` names the line and
    byte offset of the first byte that is not UTF-8."""
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise error(f"{path}: line {line}: not UTF-8 text (byte "
                    f"{raw[e.start:e.start + 1]!r} at offset {e.start})") from None


def read_utf8(path: str, error: type[UserError] = UserError, what: str = "") -> str:
    """The whole of `path` as text. `what` (e.g. "the spec") says in the message which file
    could not be opened."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise error(f"{path}: cannot open{' ' + what if what else ''} ({e.strerror})") from None
    return decode_utf8(path, raw, error)
