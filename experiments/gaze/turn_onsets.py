"""What the speaking cue says about *when* the facilitator shifts (docs/gaze_study.md §D14).

For every session of a corpus, the facilitator's shift onsets against the turn starts of its
speech (`turn_timing.turn_onsets`: the onset rate per second of the frames that lie a given
time after the latest turn start, over the rate on every frame; lift 1: the turns say nothing
about when the head moves), pooled per facilitator label and over the corpus:

* the simulated default corpus (default; its 16 sessions drawn in memory, as the corpus is
  built), whose facilitator re-orients 0.2–0.8 s after 90 % of turn changes;
* a directory of gaze tables with speech (`--corpus_dir`), e.g. a lab's recordings imported
  with their RTTM diarization (`make import-recordings`, docs/own_recordings.md).

    python -m experiments.gaze.turn_onsets [--corpus_dir=DIR] [--bin_s=0.5] [--max_lag_s=3]
        [--out=experiments/results/turn_onsets/simulator]

Writes `table.md` and `rows.jsonl` (one row per session and pooled row) to `--out`.
"""

from __future__ import annotations

import glob
import os

import numpy as np
from absl import flags

from data_prep.gaze.table import read_table
from data_prep.gaze.windows import session_stream
from ibc_jax import cli
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_jsonl, atomic_write, check_writable
from ibc_jax.tasks.gaze import turn_timing as tt

EARLY_S = 1.0   # the table's summary column: the lift over the first second after a turn start


def streams(corpus_dir: str | None, num_frames: int):
    """`[(session, label, SessionStream)]`: the tables of `corpus_dir` (each must carry speech),
    or the simulated default corpus when it is None."""
    if corpus_dir is None:
        from data_prep.gaze.simulator import default_corpus

        tables = [t for _, t, _ in default_corpus(num_frames)]
    else:
        paths = sorted(glob.glob(os.path.join(corpus_dir, "*.csv")))
        if not paths:
            raise UserError(f"--corpus_dir {corpus_dir!r}: no gaze tables (*.csv)")
        tables = [read_table(p) for p in paths]
        for p, t in zip(paths, tables, strict=True):
            if t.speaking is None or not np.any(t.speaking):
                raise UserError(f"{p}: no speech (its 'speaking' column is missing or all 0): "
                                f"import the session with its RTTM (docs/own_recordings.md)")
    return [(t.name, t.facilitator_type, session_stream(t)) for t in tables]


def early_shares(r: dict, early_s: float = EARLY_S) -> tuple[float, float]:
    """`(onsets, time)`: the shares of a `turn_onsets` result's onsets and counted frames that
    lie `[0, early_s)` s (whole bins) after a turn start; their ratio is the lift there."""
    n = int(np.sum(r["edges_s"][1:] <= early_s + 1e-9))
    if r["onsets_total"] == 0 or r["exposure_total_s"] <= 0:
        return float("nan"), float("nan")
    return (float(r["onsets"][:n].sum() / r["onsets_total"]),
            float(r["exposure_s"][:n].sum() / r["exposure_total_s"]))


KEY = f"first_{EARLY_S:g}s"


def row(name: str, label: str, r: dict, sessions: int) -> dict:
    """One JSON row of a `turn_onsets` result (arrays as lists)."""
    onsets, time = early_shares(r)
    out = {"session": name, "facilitator_type": label, "sessions": sessions,
           f"onset_share_{KEY}": onsets, f"time_share_{KEY}": time,
           f"lift_{KEY}": onsets / time if time > 0 else float("nan")}
    for k, v in r.items():
        out[k] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def table(rows: list[dict]) -> str:
    """Markdown: one line per pooled row (a label, then every session), the lift per lag bin."""
    edges = rows[0]["edges_s"]
    bins = [f"{a:g}–{b:g} s" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    lines = ["| facilitator | sessions | minutes | shift onsets | onsets / min | onsets (time) in "
             f"the first {EARLY_S:g} s | lift there | " + " | ".join(bins) + " |",
             "|---|---|---|---|---|---|---|" + "---|" * len(bins)]
    for r in rows:
        lift = " | ".join("–" if not np.isfinite(x) else f"{x:.2f}" for x in
                          np.asarray(r["lift"], float))
        lines.append(f"| {r['facilitator_type']} | {r['sessions']} | "
                     f"{r['exposure_total_s'] / 60:.1f} | {r['onsets_total']} | "
                     f"{60 * r['rate_total_per_s']:.1f} | "
                     f"{100 * r[f'onset_share_{KEY}']:.0f} % ({100 * r[f'time_share_{KEY}']:.0f}"
                     f" %) | {r[f'lift_{KEY}']:.2f} | {lift} |")
    return "\n".join(lines) + "\n"


def measure(items, bin_s: float, max_lag_s: float) -> list[dict]:
    """Rows: every session's, then each label's pooled, then every session pooled ("all")."""
    per_session, by_label = [], {}
    for name, label, s in items:
        r = tt.turn_onsets(s.fac, s, s.fac_valid, max_lag_s=max_lag_s, bin_s=bin_s)
        per_session.append(row(name, label, r, 1))
        by_label.setdefault(label, []).append(r)
    pooled = [row("pooled", label, tt.pooled_turn_onsets(rs), len(rs))
              for label, rs in by_label.items()]
    every = [r for rs in by_label.values() for r in rs]
    return per_session + pooled + [row("pooled", "all", tt.pooled_turn_onsets(every),
                                       len(every))]


def check_bins(bin_s, max_lag_s) -> None:
    """`UserError` naming the flag: `bin_s` > 0, `max_lag_s` a whole number of bins."""
    if not (np.isfinite(bin_s) and bin_s > 0):
        raise UserError(f"--bin_s must be a positive number of seconds, got {bin_s!r}")
    n = max_lag_s / bin_s
    if not (np.isfinite(n) and n >= 1 and abs(n - round(n)) < 1e-6):
        raise UserError(f"--max_lag_s must be a positive whole number of --bin_s "
                        f"({bin_s:g} s), got {max_lag_s!r}")


def define_flags() -> None:
    flags.DEFINE_string("corpus_dir", None, "Directory of gaze tables with speech (default: the "
                        "simulated default corpus, drawn in memory).")
    flags.DEFINE_integer("num_frames", 30_000, "Frames per simulated session (default corpus).")
    flags.DEFINE_float("bin_s", 0.5, "Width of a lag bin (s).")
    flags.DEFINE_float("max_lag_s", 3.0, "Lags binned up to this (s; a whole number of bins).")
    flags.DEFINE_string("out", None, "Directory for table.md and rows.jsonl (default: "
                        "experiments/results/turn_onsets/<simulator or the corpus' folder>).")


def main(argv):
    del argv
    f = flags.FLAGS
    check_bins(f.bin_s, f.max_lag_s)
    source = ("simulator" if f.corpus_dir is None
              else os.path.basename(os.path.normpath(f.corpus_dir)))
    out = check_writable(f.out or os.path.join("experiments/results/turn_onsets", source),
                         "--out")
    rows = measure(streams(f.corpus_dir, f.num_frames), f.bin_s, f.max_lag_s)
    pooled = [r for r in rows if r["session"] == "pooled"]
    text = (f"Shift onsets after a turn start, {source} ({pooled[-1]['sessions']} sessions); "
            f"lift = the onset rate at that lag / the rate on every frame.\n\n" + table(pooled))
    atomic_jsonl(os.path.join(out, "rows.jsonl"), rows)
    atomic_write(os.path.join(out, "table.md"), lambda fh: fh.write(text))
    print(text)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
