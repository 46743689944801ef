"""Rebuilds the three tables and the plots from the eval rows of earlier runs.

    python -m experiments.gaze.make_tables --rows=experiments/results/gaze_run/rows.jsonl
"""

import json
import os

from absl import flags

from experiments.gaze import report
from ibc_jax import cli
from ibc_jax.errors import UserError


def read_rows(path: str) -> list[dict]:
    """The eval rows of a `rows.jsonl`; `UserError` naming the file and line when unreadable."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.readlines()
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read the eval rows ({e})") from None
    rows = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise UserError(f"{path}: line {number}: not JSON ({e.msg})") from None
        if not isinstance(row, dict):
            raise UserError(f"{path}: line {number}: expected a JSON object per line")
        rows.append(row)
    if not rows:
        raise UserError(f"{path}: no eval rows")
    return rows


def define_flags() -> None:
    flags.DEFINE_string("rows", "experiments/results/gaze_run/rows.jsonl", "Eval rows (jsonl).")
    flags.DEFINE_string("out", None, "Output directory (default: the rows file's directory).")


def main(_):
    f = flags.FLAGS
    rows = read_rows(f.rows)
    md, _ = report.write_report(rows, f.out or os.path.dirname(f.rows))
    print(md)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
