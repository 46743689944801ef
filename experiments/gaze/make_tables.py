"""Rebuilds the three tables and the plots from the eval rows of earlier runs.

    python -m experiments.gaze.make_tables --rows=experiments/results/gaze_run/rows.jsonl
"""

import json
import os

import numpy as np
from absl import flags

from experiments.gaze import tables
from ibc_jax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("rows", "experiments/results/gaze_run/rows.jsonl", "Eval rows (jsonl).")
flags.DEFINE_string("out", None, "Output directory (default: the rows file's directory).")


def main(_):
    with open(FLAGS.rows) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    out = FLAGS.out or os.path.dirname(FLAGS.rows)
    md, csv_text = tables.make_tables(rows)
    tables.write_text(os.path.join(out, "tables.md"), md)
    tables.write_text(os.path.join(out, "tables.csv"), csv_text)
    for ft, fold in sorted({(r["facilitator_type"], r["fold"]) for r in rows}):
        ro = {r["agent"]: dict(np.load(os.path.join(r["workdir"], "rollouts.npz")))
              for r in rows if r["facilitator_type"] == ft and r["fold"] == fold
              and os.path.exists(os.path.join(r["workdir"], "rollouts.npz"))}
        if ro:
            tables.plot_trajectories(ro, os.path.join(out, f"trajectories_{ft}_fold{fold}.png"))
    print(md)


if __name__ == "__main__":
    cli.run(main)
