"""Builds the default simulated corpus (16 gaze tables) unless it is already there.

    python -m experiments.gaze.build_corpus --out data/gaze/corpus [--num_frames 30000]
"""

from __future__ import annotations

from absl import flags

from data_prep.gaze.simulator import build_corpus
from ibc_jax import cli


def define_flags() -> None:
    flags.DEFINE_string("out", "data/gaze/corpus", "Corpus directory.")
    flags.DEFINE_integer("num_frames", 30_000, "Frames per session (30 fps).")
    flags.DEFINE_integer("seed", 0, "Corpus seed.")
    flags.DEFINE_bool("force", False, "Rebuild even if every table exists.")


def main(_):
    f = flags.FLAGS
    if build_corpus(f.out, f.num_frames, f.seed, f.force):
        print(f"corpus written to {f.out}")
    else:
        print(f"corpus {f.out} complete; nothing to do (--force to rebuild)")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
