"""The gaze run's report: the paper's three tables (ASM; R² pitch / yaw; SPARC pitch / yaw)
from evaluation rows, one IBC / MSE column pair per design (the paper's protocol, then the
default design), with the paper's figures beside ours; SPARC over joined profiles; the
human-likeness table; as Markdown and CSV; trajectory plots; and `write_report`, which writes
them all (used by `run.py` and `make_tables.py`)."""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from data_prep.gaze.table import FACILITATOR_TYPES
from ibc_jax.io import atomic_directory, atomic_write, undefined_to_null

LABELS = {"teacher": "Teacher", "musician": "Musician", "music_teacher": "Music teacher"}
# Reported in the paper (shared/seed/paper.tex): {type: {agent: values}}.
PAPER = {
    "asm": {"teacher": (0.96, 0.92), "musician": (0.97, 0.95), "music_teacher": (0.96, 0.93),
            "average": (0.96, 0.93)},
    "r2": {"teacher": ((0.79, 0.13), (0.81, 0.35)), "musician": ((0.57, 0.67), (0.61, 0.75)),
           "music_teacher": ((0.83, 0.44), (0.86, 0.58)),
           "average": ((0.73, 0.41), (0.76, 0.56))},
    "sparc": {"teacher": ((-49.91, -276.60), (-244.24, -404.91)),
              "musician": ((-29.72, -178.05), (-203.50, -410.86)),
              "music_teacher": ((-35.09, -205.13), (-191.80, -435.73)),
              "average": ((-38.02, -220.82), (-213.85, -417.16))},
}


KEYS = ("asm", "asm_reached", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw",
        "sparc_pitch_human", "sparc_yaw_human", "sparc_joined_pitch", "sparc_joined_yaw",
        "sparc_joined_pitch_human", "sparc_joined_yaw_human", "num_episodes", "hold_asm",
        "hold_asm_reached", "goal_distance", "final_distance", "dwell_w1_s", "shift_amp_w1_rad",
        "dwell_median_s", "dwell_median_s_human", "shift_amp_median_rad",
        "shift_amp_median_rad_human", "shifts_per_episode", "shifts_per_episode_human",
        "speaker_gaze", "speaker_gaze_human", "train_s", "eval_s")


def designs_of(rows: list[dict]) -> list[str]:
    """The designs of `rows` in order of appearance (rows without one: the paper's)."""
    return list(dict.fromkeys(r.get("design", "paper") for r in rows))


def aggregate(rows: list[dict], design: str | None = None) -> dict:
    """`{(agent, type): {metric: mean over folds}}` plus `(agent, "average")` over types, for
    the rows of `design` (None: the first design of `rows`)."""
    if rows and design is None:
        design = designs_of(rows)[0]
    rows = [r for r in rows if r.get("design", "paper") == design]
    out = {}
    value = lambda r, k: np.nan if r.get(k) is None else float(r[k])
    for agent in ("ibc", "mse"):
        per_type = {}
        for ft in FACILITATOR_TYPES:
            rs = [r for r in rows if r["agent"] == agent and r["facilitator_type"] == ft]
            if rs:
                # Undefined metrics: NaN in memory, null in rows.jsonl.
                per_type[ft] = {k: float(np.mean([value(r, k) for r in rs])) for k in KEYS}
                per_type[ft]["folds"] = len(rs)
                per_type[ft]["num_episodes"] = int(sum(r["num_episodes"] for r in rs))
        out.update({(agent, ft): v for ft, v in per_type.items()})
        if per_type:
            avg = {k: float(np.mean([v[k] for v in per_type.values()])) for k in KEYS}
            avg["num_episodes"] = int(sum(v["num_episodes"] for v in per_type.values()))
            avg["folds"] = sum(v["folds"] for v in per_type.values())
            out[(agent, "average")] = avg
    return out


def _f(x, nd=2):
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def make_tables(rows: list[dict]) -> tuple[str, str]:
    """Returns `(markdown, csv_text)`: the paper's three tables with one IBC / MSE column pair
    per design (the paper's protocol first), the paper's figures beside them, then SPARC over
    the joined profiles and the human-likeness figures."""
    designs = designs_of(rows)
    aggs = {d: aggregate(rows, d) for d in designs}
    present = {ft for agg in aggs.values() for (_, ft) in agg}
    order = [ft for ft in FACILITATOR_TYPES if ft in present] + ["average"]
    get = lambda d, a, ft, k: aggs[d].get((a, ft), {}).get(k)
    label = lambda ft: LABELS.get(ft, "Average")
    pair = lambda d, ft, k, nd=2: f"{_f(get(d, 'ibc', ft, k), nd)} | {_f(get(d, 'mse', ft, k), nd)}"
    head = "".join(f" IBC ({d}) | MSE ({d}) |" for d in designs)
    sep = "---|---|" * len(designs)
    first = designs[0]
    md = io.StringIO()
    md.write("Designs (experiments/configs/gaze_designs.py): " + "; ".join(
        f"`{d}` = {next(r.get('design_label', d) for r in rows if r.get('design', 'paper') == d)}"
        for d in designs) + ".\n\n")
    md.write("### Table 1: average success metric (ASM, final gaze within 0.02 rad)\n\n")
    md.write(f"| |{head} IBC (published) | MSE (published) | episodes | no-move ASM |\n|---|{sep}"
             "---|---|---|---|\n")
    for ft in order:
        p = PAPER["asm"][ft]
        md.write(f"| {label(ft)} | " + " | ".join(pair(d, ft, "asm") for d in designs) +
                 f" | {p[0]:.2f} | {p[1]:.2f} | {get(first, 'ibc', ft, 'num_episodes') or '–'} | "
                 f"{_f(get(first, 'ibc', ft, 'hold_asm'))} |\n")
    md.write("\n### Table 1b: ASM *reached* (within 0.02 rad at any frame, the original particle "
             "env's form) and mean final error (rad)\n\n")
    md.write(f"| |{head.replace(') |', ') reached / final error |')} no-move reached | "
             "mean ‖goal − start‖ (rad) |\n")
    md.write(f"|---|{sep}---|---|\n")
    for ft in order:
        cells = []
        for d in designs:
            for a in ("ibc", "mse"):
                cells.append(f"{_f(get(d, a, ft, 'asm_reached'))} / "
                             f"{_f(get(d, a, ft, 'final_distance'), 3)}")
        md.write(f"| {label(ft)} | " + " | ".join(cells) +
                 f" | {_f(get(first, 'ibc', ft, 'hold_asm_reached'))} | "
                 f"{_f(get(first, 'ibc', ft, 'goal_distance'), 3)} |\n")
    def axis_rows(key: str, nd: int, published: str, human: bool) -> None:
        """Tables 2 / 3 / 3b body: `<key>_pitch / <key>_yaw` per design and agent, the
        human's (`human`), the paper's `PAPER[published]`."""
        extra, extra_sep = (" human |", "---|") if human else ("", "")
        md.write(f"| |{head}{extra} IBC (published) | MSE (published) |\n"
                 f"|---|{sep}{extra_sep}---|---|\n")
        for ft in order:
            (ip, iy), (mp, my) = PAPER[published][ft]
            cells = [f"{_f(get(d, a, ft, key + '_pitch'), nd)} / {_f(get(d, a, ft, key + '_yaw'), nd)}"
                     for d in designs for a in ("ibc", "mse")]
            if human:
                cells.append(f"{_f(get(first, 'ibc', ft, key + '_pitch_human'), nd)} / "
                             f"{_f(get(first, 'ibc', ft, key + '_yaw_human'), nd)}")
            md.write(f"| {label(ft)} | " + " | ".join(cells) +
                     f" | {ip:.2f} / {iy:.2f} | {mp:.2f} / {my:.2f} |\n")

    md.write("\n### Table 2: R² of the trajectory (pitch / yaw)\n\n")
    axis_rows("r2", 2, "r2", human=False)

    md.write("\n### Table 3: SPARC per episode (pitch / yaw; standard scale, closer to 0 = "
             "smoother; the human's beside it; the paper's values are on another scale, see "
             "Table 3b)\n\n")
    axis_rows("sparc", 2, "sparc", human=True)
    md.write("\n### Table 3b: SPARC over each cell's speed profiles joined end to end (pitch / "
             "yaw; the scale of the paper's figures)\n\n")
    axis_rows("sparc_joined", 1, "sparc", human=True)
    md.write("\n### Table 4: human-likeness, averaged over types (dwell-time and shift-amplitude "
             "distributions against the human's: Wasserstein-1; medians; shifts per episode; "
             "fraction of participant-speech frames spent looking at a speaker)\n\n")
    md.write("| design | agent | dwell W1 (s) | dwell median (s) | shift amp. W1 (rad) | shift "
             "amp. median (rad) | shifts / episode | looks at speaker | train s | eval s |\n"
             "|---|---|---|---|---|---|---|---|---|---|\n")
    for d in designs:
        for a in ("ibc", "mse"):
            g = lambda k, nd=2, a=a, d=d: _f(get(d, a, "average", k), nd)
            md.write(f"| {d} | {a.upper()} | {g('dwell_w1_s')} | {g('dwell_median_s')} | "
                     f"{g('shift_amp_w1_rad')} | {g('shift_amp_median_rad')} | "
                     f"{g('shifts_per_episode')} | {g('speaker_gaze')} | {g('train_s', 0)} | "
                     f"{g('eval_s', 0)} |\n")
    g = lambda k: _f(get(first, "ibc", "average", k))
    md.write(f"| | human | 0 | {g('dwell_median_s_human')} | 0 | "
             f"{g('shift_amp_median_rad_human')} | {g('shifts_per_episode_human')} | "
             f"{g('speaker_gaze_human')} | | |\n")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["table", "design", "facilitator_type", "agent", "ours_pitch_or_value",
                "ours_yaw", "paper_pitch_or_value", "paper_yaw", "folds", "episodes"])
    for d in designs:
        for ft in order:
            for ai, a in enumerate(("ibc", "mse")):
                folds, n = get(d, a, ft, "folds"), get(d, a, ft, "num_episodes")
                def row(t, v, y="", pv="", py="", d=d, ft=ft, a=a, folds=folds, n=n):
                    w.writerow([t, d, ft, a, v, y, pv, py, folds, n])

                row("asm", get(d, a, ft, "asm"), "", PAPER["asm"][ft][ai])
                row("asm_reached", get(d, a, ft, "asm_reached"))
                row("r2", get(d, a, ft, "r2_pitch"), get(d, a, ft, "r2_yaw"),
                    *PAPER["r2"][ft][ai])
                row("sparc", get(d, a, ft, "sparc_pitch"), get(d, a, ft, "sparc_yaw"),
                    *PAPER["sparc"][ft][ai])
                row("sparc_joined", get(d, a, ft, "sparc_joined_pitch"),
                    get(d, a, ft, "sparc_joined_yaw"), *PAPER["sparc"][ft][ai])
                for k in ("dwell_w1_s", "shift_amp_w1_rad", "shifts_per_episode",
                          "speaker_gaze"):
                    row(k, get(d, a, ft, k))
    return md.getvalue(), buf.getvalue()


def write_text(path: str, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


def json_row(row: dict) -> dict:
    """`row` for strict JSON: undefined metrics (NaN: e.g. SPARC of a motionless profile, R²
    of a constant one, see `ibc_jax.tasks.gaze.metrics`) become null, listed under
    `null_metrics`."""
    out, names = undefined_to_null(row)
    if names:
        out["null_metrics"] = {"names": names, "note": "undefined for these episodes (NaN)"}
    return out


REPORT_FILES = ("tables.md", "tables.csv", "rows.jsonl", "trajectories_*.png")


def write_report(rows: list[dict], out_dir: str) -> tuple[str, list[str]]:
    """`_write_report` into a fresh directory that replaces `out_dir` whole once it is complete
    (`ibc_jax.io.atomic_directory`): a kill never leaves new tables beside old plots."""
    with atomic_directory(out_dir, expect=REPORT_FILES) as tmp:
        md, plots = _write_report(rows, tmp)
    return md, [os.path.join(out_dir, os.path.basename(p)) for p in plots]


def _write_report(rows: list[dict], out_dir: str) -> tuple[str, list[str]]:
    """Writes `out_dir/{tables.md, tables.csv, rows.jsonl}` and one trajectory plot per
    (type, fold) whose runs kept their `rollouts.npz`; returns `(markdown, plot paths)`."""
    md, csv_text = make_tables(rows)
    write_text(os.path.join(out_dir, "tables.md"), md)
    write_text(os.path.join(out_dir, "tables.csv"), csv_text)
    write_text(os.path.join(out_dir, "rows.jsonl"),
               "".join(json.dumps(json_row(r), default=float, allow_nan=False) + "\n"
                       for r in rows))
    plots = []
    for ft, fold in sorted({(r["facilitator_type"], r["fold"]) for r in rows}):
        ro = {f"{r['agent'].upper()} ({r.get('design', 'paper')})":
              dict(np.load(os.path.join(r["workdir"], "rollouts.npz")))
              for r in rows if r["facilitator_type"] == ft and r["fold"] == fold
              and os.path.exists(os.path.join(r["workdir"], "rollouts.npz"))}
        if ro:
            path = os.path.join(out_dir, f"trajectories_{ft}_fold{fold}.png")
            plot_trajectories(ro, path)
            plots.append(path)
    return md, plots


def plot_trajectories(rollouts: dict, path: str, num: int = 3) -> None:
    """`rollouts`: {agent: npz dict with pred, true, session, start} for one (type, fold);
    plots yaw and pitch of `num` episodes, true vs each agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(rollouts.values()))
    n = min(num, len(first["true"]))
    idx = np.linspace(0, len(first["true"]) - 1, n).astype(int)
    fig, axes = plt.subplots(2, n, figsize=(4 * n, 5), squeeze=False)
    for c, e in enumerate(idx):
        for r, (axis, name) in enumerate(((0, "yaw"), (1, "pitch"))):
            ax = axes[r, c]
            ax.plot(first["true"][e, :, axis], "k-", lw=2, label="human")
            for agent, ro in rollouts.items():
                ax.plot(ro["pred"][e, :, axis], "--", label=agent)
            ax.axhline(first["goal"][e, axis], color="grey", lw=0.5)
            ax.set_xlabel("frame")
            ax.set_ylabel(f"{name} (rad)")
            if r == 0:
                ax.set_title(f"{first['session'][e]} @ {int(first['start'][e])}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True)
    plt.close(fig)
