"""The whole-session evaluation's report (`experiments.gaze.live_report`): averages over
sessions, folds, seeds and types against hand computations; the targets' verdicts; the policy
closest to the human."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.gaze import live_report

FIGS = live_report.FIGURES


def _row(label, policy, seed, **figs):
    row = {"label": label, "fold": 0, "seed": seed, "policy": policy, "session": f"s_{label}"}
    row.update({k: figs.get(k, 1.0) for k in FIGS})
    for k in FIGS:
        row[f"{k}_human"] = figs.get(f"{k}_human", 1.0)
    return row


def _rows(ibc_speaker=(0.5, 0.7), human_speaker=0.6, ibc_dwell_w1=0.1, ibc_shifts=30.0):
    rows = []
    for label, offset in (("teacher", 0.0), ("musician", 0.1)):
        for seed, v in enumerate(ibc_speaker):
            rows.append(_row(label, "ibc", seed, speaker_gaze=v + offset,
                             speaker_gaze_human=human_speaker + offset,
                             dwell_w1_s=ibc_dwell_w1, shifts_per_min=ibc_shifts,
                             shifts_per_min_human=33.0, turn_latency_median_s=0.9,
                             turn_latency_median_s_human=0.8))
        rows.append(_row(label, "current_speaker", 0, speaker_gaze=0.85,
                         speaker_gaze_human=human_speaker + offset, dwell_w1_s=3.0,
                         shifts_per_min=10.0, shifts_per_min_human=33.0))
    return rows


def test_summary_averages_seeds_then_types():
    agg = live_report.summarise(_rows())
    # per type: the mean of the two seeds; average: the mean of the types
    assert agg[("teacher", "ibc")]["speaker_gaze"] == pytest.approx(0.6)
    assert agg[("musician", "ibc")]["speaker_gaze"] == pytest.approx(0.7)
    assert agg[("average", "ibc")]["speaker_gaze"] == pytest.approx(0.65)
    assert agg[("average", "human")]["speaker_gaze"] == pytest.approx(0.65)
    assert agg[("teacher", "ibc")]["n"] == 2


def test_targets_say_met_or_not_from_the_numbers():
    met = live_report.targets(live_report.summarise(_rows()))
    assert "| looks at speaker within 0.05 | 0.65 | 0.65 | yes |" in met
    assert "| shifts / min within 15 % | 33.00 | 30.00 | yes |" in met
    assert "| dwell W1 ≤ 0.25 s | 0 | 0.10 | yes |" in met
    assert "| turn latency median within 0.2 s | 0.80 | 0.90 | yes |" in met
    missed = live_report.targets(live_report.summarise(
        _rows(ibc_speaker=(0.3, 0.3), ibc_dwell_w1=0.5, ibc_shifts=20.0)))
    assert "| looks at speaker within 0.05 | 0.65 | 0.35 | no |" in missed
    assert "| dwell W1 ≤ 0.25 s | 0 | 0.50 | no |" in missed
    assert "| shifts / min within 15 % | 33.00 | 20.00 | no |" in missed


def test_closest_names_the_policy_nearest_the_human():
    line = live_report.closest(live_report.summarise(_rows(ibc_speaker=(0.3, 0.3))))
    # the rule is 0.20 from the human's 0.65, IBC (0.35) 0.30 from it
    assert "looks at speaker: current speaker (0.20; IBC 0.30)" in line
    assert "dwell W1: ibc (0.10)" in line


def test_a_figure_no_session_defines_averages_to_nan_without_a_warning():
    import warnings

    rows = _rows()
    for r in rows:
        if r["policy"] == "current_speaker":
            r["turn_latency_median_s"] = None     # a rule that never turns: no latency
            r["dwell_w1_s"] = None if r["label"] == "teacher" else 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        agg = live_report.summarise(rows)
    assert np.isnan(agg[("teacher", "current_speaker")]["turn_latency_median_s"])
    assert np.isnan(agg[("average", "current_speaker")]["turn_latency_median_s"])
    # the defined values still average: the musician's 2.0 alone
    assert agg[("average", "current_speaker")]["dwell_w1_s"] == pytest.approx(2.0)
    assert "| average | current speaker | 0.85 | – |" in live_report.markdown(rows)
