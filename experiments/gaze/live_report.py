"""The whole-session evaluation's report (`experiments.gaze.live_eval`): one row per held-out
session, policy and seed (`session_rows`: the robot's figures against the human's,
`ibc_jax.tasks.gaze.session_metrics`), averaged over sessions, folds and seeds per facilitator
type and then over types (`summarise`); the table `sessions.md` (`markdown`: the figures, the
policy closest to the human on each, IBC against the targets) and `sessions.csv` (`to_csv`).

Units: seconds (latency, dwell), radians (amplitude), shifts per minute; W1 is the
Wasserstein-1 distance to the human's distribution (0 for the human).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from ibc_jax.tasks.gaze import rules
from ibc_jax.tasks.gaze import session_metrics as sm

POLICIES = ("ibc", "mse") + rules.RULES
FIGURES = ("speaker_gaze", "turn_latency_median_s", "turns_missed", "turn_onset_lift",
           "shifts_per_min",
           "dwell_median_s", "dwell_w1_s", "shift_amplitude_median_rad", "amplitude_w1_rad",
           "shift_sparc_mean", "latency_w1_s")
LITERATURE = {"speaker_gaze": "listeners look at the speaker 70–88 % of the time "
                              "(Vertegaal et al. 2000; Argyle & Cook 1976)"}


def session_rows(label, fold, seed, policy, runs, streams) -> list[dict]:
    rows = []
    for s in streams:
        ok = s.fac_valid.astype(bool)
        human = sm.session_figures(s.fac, s, ok)
        robot = sm.session_figures(runs[s.name]["pos"], s, ok)
        rows.append({"label": label, "fold": fold, "seed": seed, "policy": policy,
                     "session": s.name, **sm.compare(robot, human)})
    return rows


def _f(x, nd=2):
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _mean(values) -> float:
    """The mean of the defined values (None and NaN left out); NaN when none is (a rule that
    never turns after a change of speaker has no latency), without NumPy's warning."""
    v = np.array([np.nan if x is None else x for x in values], float)
    v = v[~np.isnan(v)]
    return float(v.mean()) if len(v) else float("nan")


def summarise(rows: list[dict]) -> dict:
    """`{(label, policy): {figure: mean over sessions, folds, seeds}}` plus label "average"
    (the mean over labels), and the human's figures under policy "human"."""
    out = {}
    labels = sorted({r["label"] for r in rows})
    for policy in dict.fromkeys(r["policy"] for r in rows):
        per = {}
        for label in labels:
            rs = [r for r in rows if r["policy"] == policy and r["label"] == label]
            if rs:
                mean = lambda k, rs=rs: _mean([r[k] for r in rs])
                per[label] = {k: mean(k) for k in FIGURES}
                per[label]["n"] = len(rs)
                if policy == "ibc":
                    out[(label, "human")] = {k: mean(f"{k}_human") for k in FIGURES
                                             if f"{k}_human" in rs[0]}
        out.update({(label, policy): v for label, v in per.items()})
        out[("average", policy)] = {k: _mean([v[k] for v in per.values()])
                                    for k in FIGURES}
    humans = [v for (label, p), v in out.items() if p == "human" and label != "average"]
    if humans:
        out[("average", "human")] = {k: _mean([h[k] for h in humans])
                                     for k in humans[0]}
    return out


def closest(agg: dict) -> str:
    """One line: per figure, the policy closest to the human (averaged over types) and IBC's
    distance beside it."""
    human = agg.get(("average", "human"), {})
    policies = [p for p in POLICIES if ("average", p) in agg]
    lines = []
    for k, name in (("speaker_gaze", "looks at speaker"),
                    ("turn_latency_median_s", "turn latency median"),
                    ("shifts_per_min", "shifts / min"), ("dwell_median_s", "dwell median"),
                    ("dwell_w1_s", "dwell W1"), ("amplitude_w1_rad", "amplitude W1"),
                    ("latency_w1_s", "latency W1")):
        is_w1 = k.endswith("_w1_s") or k.endswith("_w1_rad")
        gap = {p: (agg[("average", p)].get(k, np.nan) if is_w1
                   else abs(agg[("average", p)][k] - human.get(k, np.nan))) for p in policies}
        gap = {p: g for p, g in gap.items() if np.isfinite(g)}
        if not gap:
            continue
        best = min(gap, key=gap.get)
        ibc = "" if best == "ibc" or "ibc" not in gap else f"; IBC {_f(gap['ibc'])}"
        lines.append(f"{name}: {best.replace('_', ' ')} ({_f(gap[best])}{ibc})")
    return ("Closest to the human, averaged over types (distance to the human's figure, or the "
            "W1): " + "; ".join(lines) + ".\n")


# The acceptance targets of the whole-session comparison (IBC against the human, averaged over
# types): (figure, name, the test on IBC's value v and the human's h, the target in words).
TARGETS = (
    ("speaker_gaze", "looks at speaker", lambda v, h: abs(v - h) <= 0.05, "within 0.05"),
    ("shifts_per_min", "shifts / min", lambda v, h: abs(v - h) <= 0.15 * h, "within 15 %"),
    ("dwell_w1_s", "dwell W1", lambda v, h: v <= 0.25, "≤ 0.25 s"),
    ("turn_latency_median_s", "turn latency median", lambda v, h: abs(v - h) <= 0.2,
     "within 0.2 s"),
)


def targets(agg: dict) -> str:
    """IBC against the targets, averaged over types, met or not, computed from the table."""
    human, ibc = agg.get(("average", "human")), agg.get(("average", "ibc"))
    if not human or not ibc:
        return ""
    out = ["| target (IBC, averaged over types) | human | IBC | met |", "|---|---|---|---|"]
    for k, name, ok, words in TARGETS:
        h, v = human.get(k, np.nan), ibc.get(k, np.nan)
        shown_h = "0" if k.endswith("_w1_s") else _f(h)
        met = "yes" if np.isfinite(v) and ok(v, h) else "no"
        out.append(f"| {name} {words} | {shown_h} | {_f(v)} | {met} |")
    return "\n".join(out) + "\n"


def markdown(rows: list[dict]) -> str:
    agg = summarise(rows)
    labels = sorted({r["label"] for r in rows}) + ["average"]
    head = ("| type | policy | looks at speaker | turn latency median (s) | latency W1 (s) | "
            "turns missed | shifts in the 1st s after a turn (lift) | shifts / min | "
            "dwell median (s) | dwell W1 (s) | amplitude median (rad) | amplitude W1 (rad) | "
            "SPARC per shift |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    md = io.StringIO()
    md.write(head)
    for label in labels:
        for policy in ("human",) + POLICIES:
            v = agg.get((label, policy))
            if v is None:
                continue
            w1 = lambda k, v=v, policy=policy: "0" if policy == "human" else _f(v.get(k))
            md.write(f"| {label} | {policy.replace('_', ' ')} | {_f(v['speaker_gaze'])} | "
                     f"{_f(v['turn_latency_median_s'])} | {w1('latency_w1_s')} | "
                     f"{_f(v['turns_missed'])} | {_f(v['turn_onset_lift'])} | "
                     f"{_f(v['shifts_per_min'], 1)} | "
                     f"{_f(v['dwell_median_s'])} | {w1('dwell_w1_s')} | "
                     f"{_f(v['shift_amplitude_median_rad'])} | {w1('amplitude_w1_rad')} | "
                     f"{_f(v['shift_sparc_mean'])} |\n")
    md.write("\n" + closest(agg) + "\n" + targets(agg))
    seeds = sorted({r["seed"] for r in rows})
    sessions = sorted({r["session"] for r in rows})
    md.write(f"\n{len(sessions)} held-out sessions ({', '.join(sessions)}), seeds {seeds}; "
             f"{LITERATURE['speaker_gaze']}.\n")
    return md.getvalue()


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    keys = ["label", "fold", "seed", "policy", "session"] + [
        k for k in rows[0] if k not in ("label", "fold", "seed", "policy", "session")]
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()
