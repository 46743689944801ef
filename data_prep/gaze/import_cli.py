"""CLI: a lab's own recordings → a corpus directory of gaze tables, checked and reported.

    python -m data_prep.gaze.import_cli --spec=recordings.json --out=data/gaze/my_corpus \\
        [--overwrite] [--accept_signs] [--k=2]

(`make import-recordings SPEC=recordings.json OUT=data/gaze/my_corpus`.) The spec's schema and
the checks: docs/own_recordings.md and `data_prep.gaze.recordings`. A bad spec or a failed
check is one line on stderr (`error: ...`), exit code 2, and nothing written.
"""
from __future__ import annotations

import os
import sys

from absl import app, flags

from ibc_jax import cli

FLAGS = flags.FLAGS


def define_flags() -> None:
    """Defined only when run as a script, so importing this module never clashes."""
    flags.DEFINE_string("spec", None, "JSON spec of the sessions (docs/own_recordings.md).")
    flags.DEFINE_string("out", None, "Corpus directory to write (gaze tables + sidecars, "
                        "import_manifest.json, import_report.txt).")
    flags.DEFINE_bool("overwrite", False, "Replace the corpus --out holds (one this import "
                      "wrote), as a whole.")
    flags.DEFINE_bool("accept_signs", False, "Import a session even where the sign check finds "
                      "its yaw or pitch flipped (warned in the report).")
    flags.DEFINE_integer("k", 2, "Folds of the kfold splits the report previews (the run's "
                         "--config.task.k).")


def run_command(out: str, labels: list[str], k: int, speech: bool = True) -> str:
    """The `experiments.gaze.run` command that trains and evaluates on the corpus `out`
    (`speech`: the tables have speech activity, which the default design's cue needs)."""
    python = os.path.relpath(sys.executable) if os.path.abspath(sys.executable).startswith(
        os.getcwd() + os.sep) else "python"
    return (f"{python} -m experiments.gaze.run --config=experiments/configs/gaze.py:run "
            f"--config.task.corpus_dir={out} --config.task.require_participants=False "
            f"--config.task.scheme=kfold --config.task.k={k} "
            f"--config.task.folds={','.join(map(str, range(k)))} "
            f"--config.task.labels={','.join(labels)} --config.task.eval_episodes=0 "
            f"--config.task.data_dir={out.rstrip('/')}_tfds "
            f"--config.task.results_dir={out.rstrip('/')}_results"
            + ("" if speech else " --config.task.designs=paper"))


def main(argv):
    from ibc_jax.errors import UserError

    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not FLAGS.spec or not FLAGS.out:
        raise UserError("--spec and --out are required (e.g. --spec=recordings.json "
                        "--out=data/gaze/my_corpus)")
    if FLAGS.k < 2:
        raise UserError(f"--k must be >= 2, got {FLAGS.k}")
    from data_prep.gaze.recordings import import_recordings

    done = import_recordings(FLAGS.spec, FLAGS.out, overwrite=FLAGS.overwrite,
                             accept_signs=FLAGS.accept_signs, k=FLAGS.k)
    print(done["report"], end="")
    labels = sorted({r.table.facilitator_type for r in done["results"]})
    print(f"\nwrote {len(done['results'])} gaze tables to {FLAGS.out}/ "
          f"(report: {FLAGS.out}/import_report.txt)")
    speech = all(r.table.speaking is not None for r in done["results"])
    print(f"train and evaluate:\n  {run_command(FLAGS.out, labels, FLAGS.k, speech)}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
