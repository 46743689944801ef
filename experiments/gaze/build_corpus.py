"""Builds the default simulated corpus (16 gaze tables) unless it is already there.

    python -m experiments.gaze.build_corpus --out data/gaze/corpus [--num_frames 30000]
"""

from __future__ import annotations

import os

from absl import flags

from data_prep.gaze_table import meta_path, write_table
from data_prep.simulator import CORPUS, default_corpus
from ibc_jax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("out", "data/gaze/corpus", "Corpus directory.")
flags.DEFINE_integer("num_frames", 30_000, "Frames per session (30 fps).")
flags.DEFINE_integer("seed", 0, "Corpus seed.")
flags.DEFINE_bool("force", False, "Rebuild even if every table exists.")


def corpus_complete(out: str) -> bool:
    return all(os.path.exists(os.path.join(out, f"{n}.csv")) and
               os.path.exists(meta_path(os.path.join(out, f"{n}.csv"))) for n, _, _ in CORPUS)


def build_corpus(out: str, num_frames: int = 30_000, seed: int = 0, force: bool = False) -> bool:
    """Writes the tables; returns False (and writes nothing) if the corpus is complete."""
    if corpus_complete(out) and not force:
        return False
    for name, table, _ in default_corpus(num_frames, seed):
        write_table(table, os.path.join(out, f"{name}.csv"))
        print(f"  {name}: {table.num_frames} frames, {table.num_people} people, "
              f"{100 * (1 - table.valid.mean()):.1f}% invalid", flush=True)
    return True


def main(_):
    if build_corpus(FLAGS.out, FLAGS.num_frames, FLAGS.seed, FLAGS.force):
        print(f"corpus written to {FLAGS.out}")
    else:
        print(f"corpus {FLAGS.out} complete; nothing to do (--force to rebuild)")


if __name__ == "__main__":
    cli.run(main)
