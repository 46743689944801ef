"""Statistics of the simulated default corpus against the literature, as Markdown.

    python -m experiments.gaze.sim_report [--num_frames 30000] \
        [--out experiments/results/gaze_simulator_stats.md]

Simulates the 16 default sessions in memory (same seeds as the corpus), measures each with
data_prep.gaze.stats (from the trajectories, not the simulator's events) and writes one row per
session plus per-style means, next to the literature's ranges.
"""

from __future__ import annotations

import numpy as np
from absl import flags

from data_prep.gaze.simulator import default_corpus
from data_prep.gaze.stats import LITERATURE, LOOK_TOLERANCE, SHIFT_SPEED, session_statistics
from data_prep.gaze.table import FACILITATOR_TYPES
from ibc_jax import cli
from ibc_jax.io import atomic_write

STYLE_KEYS = ("facilitator_speaking_share", "facilitator_looks_at_participants_speaking",
              "facilitator_looks_at_speaker_listening", "facilitator_dwell_median_s",
              "facilitator_mean_pitch")


def report(num_frames: int) -> str:
    rows = []
    for name, table, truth in default_corpus(num_frames):
        rows.append((name, table.facilitator_type, session_statistics(table, truth.speaker)))
    keys = list(LITERATURE)
    out = [f"# Simulator statistics ({len(rows)} sessions x {num_frames} frames at 30 fps)\n",
           "Measured from the rendered gaze (data_prep/gaze/stats.py) with the project's one "
           "looked-at rule and shift segmentation (ibc_jax/tasks/gaze/metrics.py): a person "
           f"looks at j when their gaze is within {LOOK_TOLERANCE} rad of j's face "
           f"direction; shifts are runs of angular speed > {SHIFT_SPEED} rad/s. "
           "Regenerate with `make gaze-sim-report`.\n",
           "## Participants against the literature\n",
           "| statistic | literature | range used in tests | corpus mean | min | max | in range |",
           "|---|---|---|---|---|---|---|"]
    for k in keys:
        lo, hi, src = LITERATURE[k]
        v = np.array([r[2][k] for r in rows])
        ok = "yes" if ((v >= lo) & (v <= hi)).all() else f"{((v >= lo) & (v <= hi)).sum()}/16"
        out.append(f"| {k} | {src} | [{lo}, {hi}] | {v.mean():.3f} | {v.min():.3f} | "
                   f"{v.max():.3f} | {ok} |")
    out += ["", "## Facilitator styles (means over sessions)\n",
            "| style | " + " | ".join(STYLE_KEYS) + " |",
            "|---|" + "---|" * len(STYLE_KEYS)]
    for ft in FACILITATOR_TYPES:
        v = [np.mean([r[2][k] for r in rows if r[1] == ft]) for k in STYLE_KEYS]
        out.append(f"| {ft} | " + " | ".join(f"{x:.3f}" for x in v) + " |")
    out += ["", "## Per session\n", "| session | " + " | ".join(keys) + " | valid |",
            "|---|" + "---|" * (len(keys) + 1)]
    for name, _, s in rows:
        out.append(f"| {name} | " + " | ".join(f"{s[k]:.3f}" for k in keys)
                   + f" | {s['valid_fraction']:.3f} |")
    return "\n".join(out) + "\n"


def define_flags() -> None:
    flags.DEFINE_integer("num_frames", 30_000, "Frames per session.")
    flags.DEFINE_string("out", "experiments/results/gaze_simulator_stats.md", "Markdown report.")


def main(_):
    text = report(flags.FLAGS.num_frames)
    atomic_write(flags.FLAGS.out, lambda f: f.write(text))
    print(text)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
