"""The gaze runs' report: a summary table (every policy, the scripted baselines and the human,
averaged over facilitator labels and folds: ASM, R², SPARC, the human-likeness figures and the
timing error of the shifts) and
the paper's three tables per label (ASM; R² pitch / yaw; SPARC pitch / yaw), as Markdown and
CSV, with trajectory plots; `write_report` writes them all (used by `run.py` and
`make_tables.py`).

The paper's published figures stand beside ours only for the simulated corpus, which mirrors the
paper's sessions; on a corpus of your own recordings they would invite a comparison that means
nothing, and the report shows instead how the folds spread and how many episodes each figure
rests on.
"""

from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from ibc_jax.io import atomic_directory, atomic_write

LABELS = {"teacher": "Teacher", "music_teacher": "Music teacher", "musician": "Musician"}
# Reported in the paper (shared/seed/paper.tex): {metric: {type: (IBC, MSE)}}.
PUBLISHED = {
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
AGENTS = ("ibc", "mse")
KEYS = ("asm", "asm_reached", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw",
        "sparc_pitch_human", "sparc_yaw_human", "sparc_joined_pitch", "sparc_joined_yaw",
        "sparc_joined_pitch_human", "sparc_joined_yaw_human", "num_episodes", "goal_distance",
        "final_distance", "dwell_w1_s", "shift_amp_w1_rad", "dwell_median_s",
        "dwell_median_s_human", "shift_amp_median_rad", "shift_amp_median_rad_human",
        "shifts_per_episode", "shifts_per_episode_human", "speaker_gaze", "speaker_gaze_human",
        "timing_mae_frames", "timing_constant_mae_frames", "train_s", "eval_s")


def policies_of(rows: list[dict]) -> list[tuple[str, str]]:
    """The (design, agent) pairs of `rows` in order of appearance, scripted baselines last."""
    pairs = list(dict.fromkeys((r["design"], r["agent"]) for r in rows))
    return [p for p in pairs if p[0] != "scripted"] + [p for p in pairs if p[0] == "scripted"]


def labels_of(rows: list[dict]) -> list[str]:
    found = list(dict.fromkeys(r["facilitator_type"] for r in rows))
    paper = [t for t in LABELS if t in found]
    return paper + sorted(t for t in found if t not in LABELS)


def _value(r, k):
    return np.nan if r.get(k) is None else float(r[k])


def _nanmean(values):
    v = np.asarray(values, float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


def aggregate(rows: list[dict]) -> dict:
    """`{(design, agent, label): {metric: mean over folds}}` plus `label = "average"` (the mean
    over labels), each with `folds`, `num_episodes` (summed) and the per-fold ASM range."""
    out = {}
    for design, agent in policies_of(rows):
        per_label = {}
        for label in labels_of(rows):
            rs = [r for r in rows if (r["design"], r["agent"], r["facilitator_type"])
                  == (design, agent, label)]
            if not rs:
                continue
            v = {k: _nanmean([_value(r, k) for r in rs]) for k in KEYS}
            v["folds"] = len(rs)
            v["num_episodes"] = int(sum(r["num_episodes"] for r in rs))
            asms = [_value(r, "asm") for r in rs]
            v["asm_fold_min"], v["asm_fold_max"] = min(asms), max(asms)
            per_label[label] = v
            out[(design, agent, label)] = v
        if per_label:
            avg = {k: _nanmean([v[k] for v in per_label.values()]) for k in KEYS}
            avg["num_episodes"] = int(sum(v["num_episodes"] for v in per_label.values()))
            avg["folds"] = sum(v["folds"] for v in per_label.values())
            fold_asm = {}
            for r in rows:
                if (r["design"], r["agent"]) == (design, agent):
                    fold_asm.setdefault(r["fold"], []).append(_value(r, "asm"))
            means = [_nanmean(v) for v in fold_asm.values()]
            avg["asm_fold_min"], avg["asm_fold_max"] = min(means), max(means)
            out[(design, agent, "average")] = avg
    return out


def _f(x, nd=2):
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _name(design, agent):
    return agent.replace("_", "-") if design == "scripted" else f"{agent.upper()} {design}"


def is_simulated(rows: list[dict]) -> bool:
    """Whether every row comes from the simulated, paper-like corpus."""
    return all(r.get("corpus", "simulated") == "simulated" for r in rows)


def summary_table(rows: list[dict]) -> str:
    """Markdown: one line per policy (design × agent), scripted baseline and the human,
    averaged over labels and folds."""
    agg = aggregate(rows)
    pol = [p for p in policies_of(rows) if (p[0], p[1], "average") in agg]
    folds = max((agg[(d, a, "average")]["folds"] for d, a in pol), default=0)
    spread = not is_simulated(rows) or folds > len(labels_of(rows))
    md = io.StringIO()
    md.write("| policy | ASM | " + ("ASM per fold (min–max) | " if spread else "") +
             "R² pitch / yaw | SPARC pitch / yaw | shifts / episode | dwell median (s) | "
             "dwell W1 (s) | shift amp. W1 (rad) | timing MAE (frames) | looks at speaker | "
             "episodes | train s | eval s |\n")
    md.write("|---|---|" + ("---|" if spread else "") + "---|---|---|---|---|---|---|---|---|"
             "---|---|\n")
    for d, a in pol:
        v = agg[(d, a, "average")]
        g = lambda k, nd=2, v=v: _f(v.get(k), nd)
        md.write(f"| {_name(d, a)} | {g('asm')} | " +
                 (f"{g('asm_fold_min')}–{g('asm_fold_max')} | " if spread else "") +
                 f"{g('r2_pitch')} / {g('r2_yaw')} | {g('sparc_pitch')} / {g('sparc_yaw')} | "
                 f"{g('shifts_per_episode')} | {g('dwell_median_s')} | {g('dwell_w1_s')} | "
                 f"{g('shift_amp_w1_rad')} | {g('timing_mae_frames', 1)} | "
                 f"{g('speaker_gaze')} | {v['num_episodes']} | "
                 f"{g('train_s', 0)} | {g('eval_s', 0)} |\n")
    if pol:
        v = agg[(pol[0][0], pol[0][1], "average")]
        g = lambda k, nd=2: _f(v.get(k), nd)
        md.write("| human | 1.00 | " + ("| " if spread else "") +
                 f"1.00 / 1.00 | {g('sparc_pitch_human')} / {g('sparc_yaw_human')} | "
                 f"{g('shifts_per_episode_human')} | {g('dwell_median_s_human')} | 0 | 0 | 0 | "
                 f"{g('speaker_gaze_human')} | {v['num_episodes']} | | |\n")
    if is_simulated(rows):
        for i, a in enumerate(AGENTS):
            (rp, ry) = PUBLISHED["r2"]["average"][i]
            md.write(f"| {a.upper()} (published) | {PUBLISHED['asm']['average'][i]:.2f} | " +
                     ("| " if spread else "") + f"{rp:.2f} / {ry:.2f} | | | | | | | | | | |\n")
    return md.getvalue()


def fold_table(rows: list[dict]) -> str:
    """Markdown: one line per (policy, label, fold) of the learned policies: the figures, the
    sessions trained and tested on, and the episodes evaluated of those held out."""
    out = io.StringIO()
    out.write("| policy | label | fold | ASM | R² pitch / yaw | SPARC pitch / yaw | shifts / "
              "episode | train sessions | test sessions | episodes (of held out) |\n"
              "|---|---|---|---|---|---|---|---|---|---|\n")
    for r in rows:
        if r["design"] == "scripted":
            continue
        g = lambda k, nd=2, r=r: _f(_value(r, k), nd)
        out.write(f"| {_name(r['design'], r['agent'])} | {r['facilitator_type']} | {r['fold']} | "
                  f"{g('asm')} | {g('r2_pitch')} / {g('r2_yaw')} | {g('sparc_pitch')} / "
                  f"{g('sparc_yaw')} | {g('shifts_per_episode')} | "
                  f"{len(r.get('train_sessions', []))} | {len(r.get('test_sessions', []))} | "
                  f"{r['num_episodes']} ({r.get('test_episodes', '?')}) |\n")
    return out.getvalue()


def single_session_warnings(rows: list[dict]) -> list[str]:
    """One line per (label, fold) that trains or tests on a single session: its figures
    describe that recording, not the label's facilitators."""
    out, seen = [], set()
    for r in rows:
        key = (r["facilitator_type"], r["fold"])
        if r["design"] == "scripted" or key in seen:
            continue
        seen.add(key)
        for part in ("train", "test"):
            sessions = r.get(f"{part}_sessions", [])
            if len(sessions) == 1:
                out.append(f"{key[0]} fold {key[1]} {'trains' if part == 'train' else 'is tested'}"
                           f" on one session ({sessions[0]}): its figures describe that "
                           f"recording, not {key[0]!r} facilitators in general")
    return out


def make_tables(rows: list[dict]) -> tuple[str, str]:
    """`(markdown, csv_text)`: the summary, then the paper's three tables per label with one
    IBC / MSE column pair per design (the paper's protocol first); the published figures
    beside them for the simulated corpus."""
    agg = aggregate(rows)
    designs = list(dict.fromkeys(d for d, _ in policies_of(rows) if d != "scripted"))
    order = labels_of(rows) + ["average"]
    published = is_simulated(rows)
    get = lambda d, a, ft, k: agg.get((d, a, ft), {}).get(k)
    label = lambda ft: LABELS.get(ft, "Average" if ft == "average" else ft)
    pair = lambda d, ft, k, nd=2: f"{_f(get(d, 'ibc', ft, k), nd)} | {_f(get(d, 'mse', ft, k), nd)}"
    head = "".join(f" IBC {d} | MSE {d} |" for d in designs)
    sep = "---|---|" * len(designs)
    pub_head = " IBC (published) | MSE (published) |" if published else ""
    pub_sep = "---|---|" if published else ""
    first = designs[0] if designs else None
    md = io.StringIO()
    md.write("Designs (experiments/configs/gaze_designs.py): " + "; ".join(
        f"`{d}` = {next(r.get('design_description', d) for r in rows if r['design'] == d)}"
        for d in designs) + ".\n\n")
    md.write("### Summary (averaged over facilitator labels and folds)\n\n")
    md.write(summary_table(rows))
    constant = _nanmean([_value(r, "timing_constant_mae_frames") for r in rows
                         if r["design"] != "scripted"])
    if np.isfinite(constant):
        md.write(f"\nTiming MAE: the frames by which a policy's half-way crossing of start → goal "
                 f"misses the human's (goals ≥ 0.15 rad away); one on the human's median frame, "
                 f"knowing nothing of when, misses by {constant:.1f}.\n")
    if not published:
        md.write("\nA corpus of your own recordings: no published figures beside it; "
                 "'episodes' is the number of held-out episodes each figure rests on.\n")
        md.write("\n### Per fold (how the folds spread; sessions and episodes per cell)\n\n")
        md.write(fold_table(rows))
        for line in single_session_warnings(rows):
            md.write(f"\n**warning:** {line}\n")
    md.write("\n### Table 1: average success metric (ASM, final gaze within 0.02 rad)\n\n")
    md.write(f"| |{head}{pub_head} episodes | no-move ASM |\n|---|{sep}{pub_sep}---|---|\n")
    for ft in order:
        pub = ""
        if published and ft in PUBLISHED["asm"]:
            p = PUBLISHED["asm"][ft]
            pub = f" {p[0]:.2f} | {p[1]:.2f} |"
        elif published:
            pub = " – | – |"
        md.write(f"| {label(ft)} | " + " | ".join(pair(d, ft, "asm") for d in designs) +
                 f" |{pub} {get(first, 'ibc', ft, 'num_episodes') or '–'} | "
                 f"{_f(get('scripted', 'hold', ft, 'asm'))} |\n")
    md.write("\n### Table 1b: ASM *reached* (within 0.02 rad at any frame, the original particle "
             "env's form) and mean final error (rad)\n\n")
    md.write(f"| |{head.replace(' |', ' reached / final error |')} no-move reached | "
             "mean ‖goal − start‖ (rad) |\n")
    md.write(f"|---|{sep}---|---|\n")
    for ft in order:
        cells = [f"{_f(get(d, a, ft, 'asm_reached'))} / {_f(get(d, a, ft, 'final_distance'), 3)}"
                 for d in designs for a in AGENTS]
        md.write(f"| {label(ft)} | " + " | ".join(cells) +
                 f" | {_f(get('scripted', 'hold', ft, 'asm_reached'))} | "
                 f"{_f(get(first, 'ibc', ft, 'goal_distance'), 3)} |\n")

    def axis_rows(key: str, nd: int, published_key: str, human: bool) -> None:
        """Tables 2 / 3 / 3b body: `<key>_pitch / <key>_yaw` per design and agent, the
        human's (`human`), the published `PUBLISHED[published_key]`."""
        extra, extra_sep = (" human |", "---|") if human else ("", "")
        md.write(f"| |{head}{extra}{pub_head}\n|---|{sep}{extra_sep}{pub_sep}\n")
        for ft in order:
            cells = [f"{_f(get(d, a, ft, key + '_pitch'), nd)} / {_f(get(d, a, ft, key + '_yaw'), nd)}"
                     for d in designs for a in AGENTS]
            if human:
                cells.append(f"{_f(get(first, 'ibc', ft, key + '_pitch_human'), nd)} / "
                             f"{_f(get(first, 'ibc', ft, key + '_yaw_human'), nd)}")
            pub = ""
            if published:
                if ft in PUBLISHED[published_key]:
                    (ip, iy), (mp, my) = PUBLISHED[published_key][ft]
                    pub = f" {ip:.2f} / {iy:.2f} | {mp:.2f} / {my:.2f} |"
                else:
                    pub = " – | – |"
            md.write(f"| {label(ft)} | " + " | ".join(cells) + f" |{pub}\n")

    md.write("\n### Table 2: R² of the trajectory (pitch / yaw)\n\n")
    axis_rows("r2", 2, "r2", human=False)
    md.write("\n### Table 3: SPARC per episode (pitch / yaw; standard scale, closer to 0 = "
             "smoother; the human's beside it" + ("; the paper's values are on another scale, "
                                                  "see Table 3b" if published else "") + ")\n\n")
    axis_rows("sparc", 2, "sparc", human=True)
    md.write("\n### Table 3b: SPARC over each cell's speed profiles joined end to end (pitch / "
             "yaw" + ("; the scale of the paper's figures" if published else "") + ")\n\n")
    axis_rows("sparc_joined", 1, "sparc", human=True)
    return md.getvalue(), _csv(rows, agg, order, published)


def _csv(rows, agg, order, published) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["table", "design", "facilitator_type", "agent", "ours_pitch_or_value",
                "ours_yaw", "published_pitch_or_value", "published_yaw", "folds", "episodes"])
    for d, a in policies_of(rows):
        ai = AGENTS.index(a) if a in AGENTS and d != "scripted" else None
        for ft in order:
            v = agg.get((d, a, ft))
            if v is None:
                continue

            def row(t, x, y="", pub=None, v=v, d=d, a=a, ft=ft, ai=ai):
                p = pub if (published and ai is not None and pub is not None) else ("", "")
                w.writerow([t, d, ft, a, x, y, *p, v["folds"], v["num_episodes"]])

            pub = lambda k, ft=ft, ai=ai: (PUBLISHED[k][ft][ai]
                                           if ai is not None and ft in PUBLISHED[k] else None)
            asm_pub = pub("asm")
            row("asm", v["asm"], "", None if asm_pub is None else (asm_pub, ""))
            row("asm_reached", v["asm_reached"])
            row("r2", v["r2_pitch"], v["r2_yaw"], pub("r2"))
            row("sparc", v["sparc_pitch"], v["sparc_yaw"], pub("sparc"))
            row("sparc_joined", v["sparc_joined_pitch"], v["sparc_joined_yaw"], pub("sparc"))
            for k in ("dwell_w1_s", "dwell_median_s", "shift_amp_w1_rad", "shifts_per_episode",
                      "speaker_gaze"):
                row(k, v[k])
    return buf.getvalue()


def write_text(path: str, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


# What a report directory holds: `write_report` replaces only a directory of these.
REPORT_FILES = ("tables.md", "tables.csv", "rows.jsonl", "trajectories_*.png")


def write_report(rows: list[dict], out_dir: str) -> tuple[str, list[str]]:
    """Writes `out_dir/{tables.md, tables.csv, rows.jsonl}` and one trajectory plot per
    (label, fold) whose runs kept their `rollouts.npz`, into a fresh directory that replaces
    `out_dir` whole once complete (`ibc_jax.io.atomic_directory`: a kill never leaves new
    tables beside old plots; a directory holding other files is refused); returns
    `(markdown, plot paths)`."""
    from experiments.gaze.pipeline import json_row

    md, csv_text = make_tables(rows)
    plots = []
    with atomic_directory(out_dir, expect=REPORT_FILES) as tmp:
        write_text(os.path.join(tmp, "tables.md"), md)
        write_text(os.path.join(tmp, "tables.csv"), csv_text)
        write_text(os.path.join(tmp, "rows.jsonl"),
                   "".join(json.dumps(json_row(r), default=float, allow_nan=False) + "\n"
                           for r in rows))
        for ft, fold in sorted({(r["facilitator_type"], r["fold"]) for r in rows}):
            ro = {f"{r['agent'].upper()} {r['design']}":
                  dict(np.load(os.path.join(r["workdir"], "rollouts.npz")))
                  for r in rows if r["facilitator_type"] == ft and r["fold"] == fold
                  and "workdir" in r and os.path.exists(os.path.join(r["workdir"],
                                                                     "rollouts.npz"))}
            if ro:
                name = f"trajectories_{ft}_fold{fold}.png"
                plot_trajectories(ro, os.path.join(tmp, name))
                plots.append(os.path.join(out_dir, name))
    return md, plots


def plot_trajectories(rollouts: dict, path: str, num: int = 3) -> None:
    """`rollouts`: {policy: npz dict with pred, true, goal, session, start} for one (label,
    fold); plots yaw and pitch of `num` episodes, the human's against each policy's."""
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
            for policy, ro in rollouts.items():
                ax.plot(ro["pred"][e, :, axis], "--", label=policy)
            ax.axhline(first["goal"][e, axis], color="grey", lw=0.5)
            ax.set_xlabel("frame")
            ax.set_ylabel(f"{name} (rad)")
            if r == 0:
                ax.set_title(f"{first['session'][e]} @ {int(first['start'][e])}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True)
    plt.close(fig)
