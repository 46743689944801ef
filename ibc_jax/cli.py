"""Running absl scripts: a user error is one line on stderr and exit code 2, not a traceback.

User errors are `UserError`s raised by `main`; file-system errors (an `OSError` such as a full
disk, a read-only directory, a file where a directory should be: `ibc_jax.io.USER_ERRNOS`),
reported with the path the OS names; and bad command lines: an unknown or malformed
flag, a config file (`ml_collections.config_flags`) that is missing or whose `get_config` fails,
an override of a config field that does not exist (`--config.foo.bar=1`). ml_collections parses
the default config file and its overrides already when the flag is defined (at import), so
scripts define config flags with `define_config_file`, which reports those errors the same way.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Callable

from absl import app, flags

from ibc_jax.errors import UserError
from ibc_jax.io import USER_ERRNOS, fs_error

EXIT_USER_ERROR = 2
# Scripts import TensorFlow (the data layer) before `main` runs: its C++ INFO lines are off
# unless the user asks for them (`IBC_VERBOSE=1` or their own TF_CPP_MIN_LOG_LEVEL).
if not os.environ.get("IBC_VERBOSE"):
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    # TF only reads shards here (no arithmetic): its oneDNN notice is noise.
    os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")


def _fail(message: str):
    print(f"error: {message}", file=sys.stderr, flush=True)
    sys.exit(EXIT_USER_ERROR)


def guarded(main: Callable) -> Callable:
    """`main` with each `UserError`, and each `OSError` of a file-system condition the user can
    fix (`USER_ERRNOS`: disk full, read-only, not a directory, ...), printed as
    `error: <message>` (one line naming the path) and `SystemExit(2)`."""

    def wrapped(argv):
        try:
            return main(argv)
        except UserError as e:
            _fail(str(e))
        except OSError as e:
            if e.errno not in USER_ERRNOS:
                raise
            _fail(str(fs_error(e, "(the OS names no file)", "file-system error")))

    wrapped.__name__ = getattr(main, "__name__", "main")
    wrapped.__doc__ = main.__doc__
    return wrapped


def _one_line(e: BaseException) -> str:
    """The gist of a flag-parsing error: ml_collections embeds whole tracebacks in messages
    ("Error whilst parsing config file: ... Traceback ... ValueError: ..."), keep the ends."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    if not lines:
        return type(e).__name__
    if any(line.startswith("Traceback") for line in lines):
        return f"{lines[0]} {lines[-1]}"
    return " ".join(lines)


def _missing_field(e: BaseException, argv: list[str]) -> str:
    """`--config.foo.bar=1: config has no field 'foo'` for the KeyError / AttributeError that
    ml_collections raises on an override of a field that does not exist."""
    while e.args and isinstance(e.args[0], BaseException):  # AttributeError(KeyError(...))
        e = e.args[0]
    text = str(e.args[0]) if e.args else str(e)
    lines = [line for line in text.splitlines() if line.strip()]
    key = lines[0].strip("'\"") if lines else "?"
    hint = " " + " ".join(lines[1:]).strip() if len(lines) > 1 else ""
    overrides = [a.split("=", 1)[0] for a in argv[1:] if re.match(r"^--?[\w.]+\.", a)
                 and key in re.split(r"[.\[\]]", a.split("=", 1)[0])]
    flag = overrides[-1] if overrides else "a config override"
    return f"{flag}: the config has no field {key!r}{hint}"


def _check_config_files() -> None:
    """Every config-file flag names a file that exists and loaded (ml_collections otherwise
    defers the error until the config is first used)."""
    if "ml_collections" not in sys.modules:  # no config flag can have been defined
        return
    from ml_collections.config_flags.config_flags import ConfigFileFlagParser

    for name in list(flags.FLAGS):
        flag = flags.FLAGS[name]
        if name != flag.name or not isinstance(flag.parser, ConfigFileFlagParser):
            continue
        path = str(flag.config_filename or "")
        file = path.split(":", 1)[0]
        if not os.path.isfile(file):
            _fail(f"--{name}={path}: config file {file!r} not found")
        value = flag.value
        if value is not None and type(value).__name__ == "_ErrorConfig":
            error = object.__getattribute__(value, "_error")
            _fail(f"--{name}={path}: cannot load the config file ({_one_line(error)})")


def parse_flags(argv: list[str]) -> list[str]:
    """absl's flag parsing, with every error (flag or config file) as one line and exit 2."""
    try:
        rest = flags.FLAGS(argv)
    except (KeyError, AttributeError) as e:  # ml_collections: override of a missing field
        _fail(_missing_field(e, argv))
    except (flags.Error, ValueError, TypeError, OSError) as e:
        _fail(_one_line(e))
    _check_config_files()
    return rest


def define_config_file(name: str, default: str | None = None, help_string: str = "Config file.",
                       **kwargs):
    """`config_flags.DEFINE_config_file`, with its errors (raised at import when `--<name>` is
    not on the command line but overrides of it are) as one line and exit 2."""
    from ml_collections import config_flags

    try:
        return config_flags.DEFINE_config_file(name, default, help_string, **kwargs)
    except (KeyError, AttributeError) as e:
        _fail(_missing_field(e, sys.argv))
    except (flags.Error, ValueError, TypeError, OSError) as e:
        _fail(_one_line(e))


def run(main: Callable) -> None:
    """`absl.app.run(main)`, with user errors and bad command lines reported as one line (see
    `guarded`, `parse_flags`)."""
    app.run(guarded(main), flags_parser=parse_flags)


def quiet_libraries() -> None:
    """Library chatter off: absl / orbax / JAX / TensorFlow INFO logs and TFDS progress bars
    (set `IBC_VERBOSE=1` to keep them). Call at the start of `main`."""
    import logging as py_logging

    if os.environ.get("IBC_VERBOSE"):
        return
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from absl import logging as absl_logging

    absl_logging.set_verbosity(absl_logging.WARNING)
    for name in ("orbax", "jax", "tensorflow", "tensorflow_datasets", "absl"):
        py_logging.getLogger(name).setLevel(py_logging.WARNING)
    # TFDS warns about every builder config it was not shipped with (ours are all custom) and
    # about the empty version folder of shards it is about to write.
    py_logging.getLogger("absl").addFilter(
        lambda record: not any(text in record.getMessage() for text in (
            "Using custom data configuration", "has no dataset_info.json")))
    if "tensorflow_datasets" in sys.modules:
        sys.modules["tensorflow_datasets"].disable_progress_bar()


def stage(text: str) -> None:
    """One line announcing a stage of a long job (flushed, so it shows in logs at once)."""
    print(f"» {text}", flush=True)


def note(text: str) -> None:
    """One indented line under the current stage."""
    print(f"  {text}", flush=True)
