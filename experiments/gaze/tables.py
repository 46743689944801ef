"""The gaze run's report: the paper's three tables (ASM; R² pitch / yaw; SPARC pitch / yaw)
from evaluation rows, with the paper's figures beside ours, as Markdown and CSV; trajectory
plots; and `write_report`, which writes them all (used by `run.py` and `make_tables.py`)."""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from data_prep.gaze.table import FACILITATOR_TYPES
from ibc_jax.io import atomic_write, undefined_to_null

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


def aggregate(rows: list[dict]) -> dict:
    """`{(agent, type): {metric: mean over folds}}` plus `(agent, "average")` over types."""
    out = {}
    keys = ("asm", "asm_reached", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw",
            "num_episodes", "hold_asm", "hold_asm_reached", "goal_distance", "final_distance")
    for agent in ("ibc", "mse"):
        per_type = {}
        for ft in FACILITATOR_TYPES:
            rs = [r for r in rows if r["agent"] == agent and r["facilitator_type"] == ft]
            if rs:
                # Undefined metrics: NaN in memory, null in rows.jsonl.
                per_type[ft] = {k: float(np.mean([np.nan if r.get(k) is None else r[k]
                                                  for r in rs])) for k in keys}
                per_type[ft]["folds"] = len(rs)
                per_type[ft]["num_episodes"] = int(sum(r["num_episodes"] for r in rs))
        out.update({(agent, ft): v for ft, v in per_type.items()})
        if per_type:
            avg = {k: float(np.mean([v[k] for v in per_type.values()])) for k in keys}
            avg["num_episodes"] = int(sum(v["num_episodes"] for v in per_type.values()))
            avg["folds"] = sum(v["folds"] for v in per_type.values())
            out[(agent, "average")] = avg
    return out


def _f(x, nd=2):
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def make_tables(rows: list[dict]) -> tuple[str, str]:
    """Returns `(markdown, csv_text)`."""
    agg = aggregate(rows)
    order = [ft for ft in FACILITATOR_TYPES if ("ibc", ft) in agg or ("mse", ft) in agg] + ["average"]
    get = lambda a, ft, k: agg.get((a, ft), {}).get(k)
    md = io.StringIO()
    md.write("### Table 1: average success metric (ASM, final gaze within 0.02 rad; "
             "*reached*: within 0.02 rad at any frame, the original particle env's form)\n\n")
    md.write("| | IBC (ours) | MSE (ours) | IBC (paper) | MSE (paper) | episodes | no-move "
             "ASM | reached IBC / MSE / no-move | mean ‖goal − start‖ (rad) | "
             "final error IBC / MSE (rad) |\n")
    md.write("|---|---|---|---|---|---|---|---|---|---|\n")
    for ft in order:
        p = PAPER["asm"][ft]
        md.write(f"| {LABELS.get(ft, 'Average')} | {_f(get('ibc', ft, 'asm'))} | "
                 f"{_f(get('mse', ft, 'asm'))} | {p[0]:.2f} | {p[1]:.2f} | "
                 f"{get('ibc', ft, 'num_episodes') or '–'} | {_f(get('ibc', ft, 'hold_asm'))} | "
                 f"{_f(get('ibc', ft, 'asm_reached'))} / {_f(get('mse', ft, 'asm_reached'))} / "
                 f"{_f(get('ibc', ft, 'hold_asm_reached'))} | "
                 f"{_f(get('ibc', ft, 'goal_distance'), 3)} | "
                 f"{_f(get('ibc', ft, 'final_distance'), 3)} / "
                 f"{_f(get('mse', ft, 'final_distance'), 3)} |\n")
    md.write("\n### Table 2: R² of the trajectory (pitch / yaw)\n\n")
    md.write("| | IBC (ours) | MSE (ours) | IBC (paper) | MSE (paper) |\n|---|---|---|---|---|\n")
    for ft in order:
        (ip, iy), (mp, my) = PAPER["r2"][ft]
        md.write(f"| {LABELS.get(ft, 'Average')} | {_f(get('ibc', ft, 'r2_pitch'))} / "
                 f"{_f(get('ibc', ft, 'r2_yaw'))} | {_f(get('mse', ft, 'r2_pitch'))} / "
                 f"{_f(get('mse', ft, 'r2_yaw'))} | {ip:.2f} / {iy:.2f} | {mp:.2f} / {my:.2f} |\n")
    md.write("\n### Table 3: SPARC (pitch / yaw; standard scale, closer to 0 = smoother; the "
             "paper's values are on another, unstated scale)\n\n")
    md.write("| | IBC (ours) | MSE (ours) | IBC (paper) | MSE (paper) |\n|---|---|---|---|---|\n")
    for ft in order:
        (ip, iy), (mp, my) = PAPER["sparc"][ft]
        md.write(f"| {LABELS.get(ft, 'Average')} | {_f(get('ibc', ft, 'sparc_pitch'))} / "
                 f"{_f(get('ibc', ft, 'sparc_yaw'))} | {_f(get('mse', ft, 'sparc_pitch'))} / "
                 f"{_f(get('mse', ft, 'sparc_yaw'))} | {ip:.2f} / {iy:.2f} | "
                 f"{mp:.2f} / {my:.2f} |\n")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["table", "facilitator_type", "agent", "ours_pitch_or_value", "ours_yaw",
                "paper_pitch_or_value", "paper_yaw", "folds", "episodes"])
    for ft in order:
        for ai, a in enumerate(("ibc", "mse")):
            folds, n = get(a, ft, "folds"), get(a, ft, "num_episodes")
            w.writerow(["asm", ft, a, get(a, ft, "asm"), "", PAPER["asm"][ft][ai], "", folds, n])
            w.writerow(["asm_reached", ft, a, get(a, ft, "asm_reached"), "", "", "", folds, n])
            w.writerow(["r2", ft, a, get(a, ft, "r2_pitch"), get(a, ft, "r2_yaw"),
                        *PAPER["r2"][ft][ai], folds, n])
            w.writerow(["sparc", ft, a, get(a, ft, "sparc_pitch"), get(a, ft, "sparc_yaw"),
                        *PAPER["sparc"][ft][ai], folds, n])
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


def write_report(rows: list[dict], out_dir: str) -> tuple[str, list[str]]:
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
        ro = {r["agent"]: dict(np.load(os.path.join(r["workdir"], "rollouts.npz")))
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
                ax.plot(ro["pred"][e, :, axis], "--", label=agent.upper())
            ax.axhline(first["goal"][e, axis], color="grey", lw=0.5)
            ax.set_xlabel("frame")
            ax.set_ylabel(f"{name} (rad)")
            if r == 0:
                ax.set_title(f"{first['session'][e]} @ {int(first['start'][e])}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True)
    plt.close(fig)
