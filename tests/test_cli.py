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
