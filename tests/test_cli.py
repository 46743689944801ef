"""Scripts: a user error is one line on stderr and exit code 2; other errors keep tracebacks."""

import subprocess
import sys
import textwrap

import pytest

from ibc_jax import cli
from ibc_jax.errors import UserError


def test_guarded_turns_a_user_error_into_one_line_and_exit_2(capsys):
    def main(argv):
        raise UserError("table.csv: line 3, column 'yaw': not a number ('x')")

    with pytest.raises(SystemExit) as exit_info:
        cli.guarded(main)(["prog"])
    assert exit_info.value.code == cli.EXIT_USER_ERROR == 2
    err = capsys.readouterr().err
    assert err == "error: table.csv: line 3, column 'yaw': not a number ('x')\n"


def test_guarded_passes_results_and_programming_errors_through():
    assert cli.guarded(lambda argv: 7)(["prog"]) == 7
    with pytest.raises(ZeroDivisionError):
        cli.guarded(lambda argv: 1 / 0)(["prog"])


def test_a_script_prints_no_traceback_for_a_user_error(tmp_path):
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent("""
        from ibc_jax import cli
        from ibc_jax.errors import UserError

        def main(argv):
            raise UserError("bad.csv: missing column 'yaw'")

        if __name__ == "__main__":
            cli.run(main)
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "error: bad.csv: missing column 'yaw'"


CONFIG_SCRIPT = textwrap.dedent("""
    from absl import flags
    from ibc_jax import cli

    cli.define_config_file("config", {default!r}, "Config file.")

    def main(argv):
        print("width", flags.FLAGS.config.network.width)

    if __name__ == "__main__":
        cli.run(main)
""")

CONFIG_FILE = textwrap.dedent("""
    import ml_collections

    def get_config(schedule=None):
        if schedule not in (None, "small"):
            raise ValueError(f"schedule must be None or 'small', got {schedule!r}")
        return ml_collections.ConfigDict({"network": {"width": 16 if schedule else 256}})
""")


@pytest.mark.parametrize("args, message", [
    ([], "width 256"),  # the default config file, no error
    (["--config.network.width=8"], "width 8"),
    (["--config.foo.bar=1"], "error: --config.foo.bar: the config has no field 'foo'"),
    (["--config=cfg.py:small", "--config.network.widht=8"],
     "error: --config.network.widht: the config has no field 'widht'"),
    (["--config=nowhere.py"], "error: --config=nowhere.py: config file 'nowhere.py' not found"),
    (["--config=cfg.py:large"], "schedule must be None or 'small', got 'large'"),
    (["--config.network.width=abc"], "--config.network.width=abc"),
])
def test_config_flag_errors_are_one_line(tmp_path, args, message):
    (tmp_path / "cfg.py").write_text(CONFIG_FILE)
    (tmp_path / "script.py").write_text(CONFIG_SCRIPT.format(default="cfg.py"))
    proc = subprocess.run([sys.executable, "script.py", *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    if message.startswith("width"):
        assert proc.returncode == 0 and proc.stdout.strip() == message, proc.stderr
        return
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr


@pytest.mark.parametrize("error, line", [
    (OSError(28, "No space left on device", "runs/x/metrics.jsonl"),
     "error: runs/x/metrics.jsonl: file-system error (No space left on device; the disk is "
     "full: free space or choose another directory)"),
    (OSError(30, "Read-only file system", "/mnt/ro/tables.md"),
     "error: /mnt/ro/tables.md: file-system error (Read-only file system; read-only file "
     "system: choose another directory)"),
    (NotADirectoryError(20, "Not a directory", "runs/file/x"),
     "error: runs/file/x: file-system error (Not a directory; a file stands where a directory "
     "is needed: move it or choose another path)"),
])
def test_guarded_turns_a_file_system_error_into_one_line_and_exit_2(capsys, error, line):
    def main(argv):
        raise error

    with pytest.raises(SystemExit) as exit_info:
        cli.guarded(main)(["prog"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == line + "\n"


def test_guarded_keeps_the_traceback_of_other_os_errors():
    def main(argv):
        raise OSError(5000, "made up")

    with pytest.raises(OSError, match="made up"):
        cli.guarded(main)(["prog"])
