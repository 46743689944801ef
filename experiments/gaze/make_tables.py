"""Rebuilds the three tables and the plots from the eval rows of earlier runs.

    python -m experiments.gaze.make_tables --rows=experiments/results/gaze_run/rows.jsonl
"""

import json
import os

from absl import flags

from experiments.gaze import tables
from ibc_jax import cli


def define_flags() -> None:
    flags.DEFINE_string("rows", "experiments/results/gaze_run/rows.jsonl", "Eval rows (jsonl).")
    flags.DEFINE_string("out", None, "Output directory (default: the rows file's directory).")


def main(_):
    f = flags.FLAGS
    with open(f.rows) as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    md, _ = tables.write_report(rows, f.out or os.path.dirname(f.rows))
    print(md)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
