"""When shifts begin after turn starts: `turn_timing.turn_starts`, `shift_onsets`,
`turn_onsets`, `pooled_turn_onsets` against hand-made sessions, and the script
`experiments.gaze.turn_onsets` on the simulator and on imported recordings."""

import os

import numpy as np
import pytest

from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import turn_timing as tt
from ibc_jax.tasks.gaze.primitives import min_jerk
from ibc_jax.tasks.gaze.session import SessionStream

FPS = 20.0
A, B = np.array([0.3, -0.1]), np.array([-0.4, 0.05])


def stream_of(fac, speaking, fps=FPS):
    t = len(fac)
    return SessionStream(name="hand", label="teacher", fps=fps, fac=np.asarray(fac, float),
                         fac_valid=np.ones(t), faces=np.zeros((t, 5, 2)),
                         participants=np.zeros((t, 5, 2)), present=np.ones((t, 5)),
                         gaze_valid=np.ones((t, 5)), speaking=speaking)


def shifts_at(t, onsets, frames=8, targets=(A, B)):
    """`[t, 2]`: minimum-jerk shifts over `frames` from each of `onsets`, alternating between
    the `targets`, fixations between."""
    x = np.tile(targets[0], (t, 1)).astype(float)
    here = targets[0]
    for i, o in enumerate(onsets):
        there = targets[(i + 1) % len(targets)]
        tau = np.clip((np.arange(t) - o) / frames, 0, 1)[:, None]
        x = np.where((np.arange(t) >= o)[:, None], here + (there - here) * min_jerk(tau), x)
        here = there
    return x


def turns_every(t, period, first=0):
    """`[t, 6]` speech: seats 1 and 2 take turns of `period` frames from `first` on."""
    spk = np.zeros((t, 6))
    for i, s in enumerate(range(first, t, period)):
        spk[s:s + period, 1 + i % 2] = 1
    return spk


def test_turn_starts_are_each_new_voice_overlaps_included():
    spk = np.zeros((40, 6))
    spk[0:10, 0] = 1          # the facilitator from the first frame
    spk[10:20, 1] = 1         # a turn change on frame 10
    spk[15:25, 2] = 1         # seat 2 starts over seat 1 on frame 15
    spk[30:35, 1] = 1         # after a pause
    assert tt.turn_starts(spk).tolist() == [0, 10, 15, 30]
    assert tt.turn_starts(np.zeros((5, 6))).tolist() == []


def test_shift_onsets_find_each_shift_under_estimator_noise_and_only_those():
    onsets = [40, 130, 220, 300]
    clean = shifts_at(400, onsets)
    for seed in range(3):
        noisy = clean + 0.01 * np.random.default_rng(seed).standard_normal(clean.shape)
        found = tt.shift_onsets(noisy, 25.0)
        assert len(found) == len(onsets)
        # The 0.2 s mean (5 frames at 25 fps) moves an onset at most 2 frames earlier.
        assert np.all((found >= np.array(onsets) - 3) & (found <= np.array(onsets) + 2))
        # Without the mean the same noise crosses the threshold many times.
        assert len(tt.shift_onsets(noisy, 25.0, smooth_s=0.0, min_amplitude=0.0)) > 3 * len(onsets)
    # A shift below the amplitude floor is not one.
    small = shifts_at(200, [50], frames=4, targets=(A, A + [0.08, 0.0]))   # peaks at 0.9 rad/s
    assert len(tt.shift_onsets(small, 25.0, smooth_s=0.0)) == 0
    assert tt.shift_onsets(small, 25.0, smooth_s=0.0, min_amplitude=0.05).tolist() in (
        [49], [50], [51])


def test_turn_onsets_bins_the_lags_and_exposure_by_hand():
    # Turns every 60 frames (3 s at 20 fps) from frame 0; a shift launched 10 frames (0.5 s)
    # after each, detected a frame or two later: every onset lies in the bin [0.5, 0.75) s.
    t, period = 1200, 60
    launch = np.arange(0, t - period, period) + 10
    stream = stream_of(shifts_at(t, launch), turns_every(t, period))
    r = tt.turn_onsets(stream.fac, stream, max_lag_s=3.0, bin_s=0.25, smooth_s=0.0)
    assert r["onsets_total"] == len(launch)
    assert r["onsets"].tolist() == [0, 0, len(launch)] + [0] * 9
    # Every turn lasts 3 s = 12 bins of 5 frames: each bin's exposure is 20 turns · 0.25 s.
    np.testing.assert_allclose(r["exposure_s"], np.full(12, 20 * 0.25))
    assert r["exposure_total_s"] == pytest.approx(t / FPS)
    np.testing.assert_allclose(r["rate_total_per_s"], len(launch) / (t / FPS))
    # All onsets in one of 12 equally exposed bins: that bin's lift is 12, the others' 0.
    np.testing.assert_allclose(r["lift"], [0, 0, 12] + [0] * 9)


def test_frames_before_the_first_turn_and_unusable_frames_do_not_count():
    t = 400
    spk = turns_every(t, 100, first=100)
    x = shifts_at(t, [30, 130, 250])            # the first shift comes before any turn
    valid = np.ones(t, bool)
    valid[240:280] = False                      # the third falls in a tracking gap
    stream = stream_of(x, spk)
    r = tt.turn_onsets(x, stream, valid, max_lag_s=5.0, bin_s=1.0, smooth_s=0.0)
    assert r["onsets_total"] == 1
    assert r["exposure_total_s"] == pytest.approx((300 - 40) / FPS)
    assert r["onsets"].tolist() == [0, 1, 0, 0, 0]      # frame 130: 1.5 s after frame 100


def test_onsets_independent_of_the_turns_have_a_lift_near_one():
    t, period = 12_000, 50
    for seed in range(3):
        rng = np.random.default_rng(seed)
        launch = np.sort(rng.choice(np.arange(20, t - 20, 40), 120, replace=False))
        stream = stream_of(shifts_at(t, launch), turns_every(t, period))
        r = tt.turn_onsets(stream.fac, stream, max_lag_s=2.5, bin_s=0.5, smooth_s=0.0)
        assert r["onsets_total"] == 120
        assert np.all(np.abs(r["lift"] - 1) < 0.5)


def test_pooled_turn_onsets_sum_the_sessions():
    t = 600
    parts = []
    for k in (1, 2):
        s = stream_of(shifts_at(t, np.arange(20, t - 40, 60 * k) + 5), turns_every(t, 60))
        parts.append(tt.turn_onsets(s.fac, s, max_lag_s=2.0, bin_s=0.5, smooth_s=0.0))
    pooled = tt.pooled_turn_onsets(parts)
    np.testing.assert_array_equal(pooled["onsets"], parts[0]["onsets"] + parts[1]["onsets"])
    np.testing.assert_allclose(pooled["exposure_s"], parts[0]["exposure_s"]
                               + parts[1]["exposure_s"])
    assert pooled["rate_total_per_s"] == pytest.approx(
        (parts[0]["onsets_total"] + parts[1]["onsets_total"]) / (2 * t / FPS))
    still = stream_of(np.zeros((t, 2)), turns_every(t, 60))
    other = tt.turn_onsets(still.fac, still, bin_s=0.25)
    with pytest.raises(ValueError, match="lag bins differ"):
        tt.pooled_turn_onsets([parts[0], other])
    with pytest.raises(ValueError, match="at least one"):
        tt.pooled_turn_onsets([])


def test_the_simulators_facilitator_shifts_after_turn_starts():
    from experiments.gaze import turn_onsets as script

    rows = script.measure(script.streams(None, 6000), bin_s=0.5, max_lag_s=3.0)
    pooled = {r["facilitator_type"]: r for r in rows if r["session"] == "pooled"}
    assert set(pooled) == {"teacher", "music_teacher", "musician", "all"}
    assert pooled["all"]["sessions"] == 16 and len(rows) == 16 + 4
    # It re-orients 0.2–0.8 s after 90 % of turn changes (simulator.SimConfig): onsets in the
    # first second after a turn start come well above their share of the time, for every style.
    for label, r in pooled.items():
        assert r["lift_first_1s"] > 1.3, label
        # … and the shifts a turn brought forward are missing after it (1–1.5 s: 0.43–0.78).
        assert r["lift"][0] > 1.3 and r["lift"][2] < 0.9, label
    text = script.table([r for r in rows if r["session"] == "pooled"])
    assert text.count("\n") == 2 + 4 and "| all | 16 |" in text


def test_the_script_reads_imported_recordings_and_refuses_tables_without_speech(tmp_path):
    from data_prep.gaze.recordings import import_recordings
    from data_prep.gaze.table import read_table, write_table
    from experiments.gaze import turn_onsets as script

    out = tmp_path / "corpus"
    spec = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "recordings",
                        "recordings.json")
    import_recordings(spec, str(out))
    items = script.streams(str(out), 0)
    assert [n for n, _, _ in items] == ["ex1", "ex2", "ex3"]
    rows = script.measure(items, bin_s=0.5, max_lag_s=3.0)
    every = rows[-1]
    assert every["facilitator_type"] == "all" and every["sessions"] == 3
    # Three 30-s sessions at 25 fps, each after its first turn start.
    assert 60 < every["exposure_total_s"] <= 90 and every["onsets_total"] > 10
    table = read_table(str(out / "ex2.csv"))
    table.speaking = None
    silent = tmp_path / "silent"
    silent.mkdir()
    write_table(table, str(silent / "ex2.csv"))
    with pytest.raises(UserError, match=r"ex2\.csv: no speech"):
        script.streams(str(silent), 0)
    with pytest.raises(UserError, match="no gaze tables"):
        script.streams(str(tmp_path / "empty"), 0)


@pytest.mark.parametrize("bin_s, max_lag_s, match", [(0.0, 3.0, "--bin_s"),
                                                     (0.5, 1.2, "--max_lag_s"),
                                                     (0.5, 0.0, "--max_lag_s")])
def test_bad_bins_are_named(bin_s, max_lag_s, match):
    from experiments.gaze import turn_onsets as script

    with pytest.raises(UserError, match=match):
        script.check_bins(bin_s, max_lag_s)
    script.check_bins(0.5, 3.0)


def test_episode_turn_onsets_read_each_frames_lag_from_its_session_by_hand():
    # Four 50-frame episodes at 20 fps, each with one shift launched on frame 20; their frames
    # lie `offset + k` frames after their session's latest turn start.
    offsets = np.array([0, 5, 30, -30])          # the last: no turn before frame 30
    lags = offsets[:, None] + np.arange(50)[None]
    lags = np.where(lags >= 0, lags, -1)
    paths = np.stack([shifts_at(50, [20]) for _ in offsets])
    r = tt.episode_turn_onsets(paths, lags, FPS, max_lag_s=3.0, bin_s=0.5, smooth_s=0.0)
    # Onset lags 20, 25, 50 and −1 (not counted): bins 2, 2 and 5 of 0.5 s (10 frames).
    assert r["onsets_total"] == 3
    assert r["onsets"].tolist() == [0, 0, 2, 0, 0, 1]
    assert r["exposure_total_s"] == pytest.approx((50 + 50 + 50 + 20) / FPS)
    want = np.bincount(np.floor(lags[lags >= 0] / 10).astype(int), minlength=20)[:6] / FPS
    np.testing.assert_allclose(r["exposure_s"], want)
    # A shift under way on the first frame is no onset of the episode.
    under_way = shifts_at(60, [5], frames=10)[8:58]             # frames 5–15 of the recording
    assert tt.shift_onsets(under_way, FPS, smooth_s=0.0).tolist() == [0]
    r0 = tt.episode_turn_onsets(under_way[None], np.arange(50)[None], FPS, smooth_s=0.0)
    assert r0["onsets_total"] == 0


def test_mismatched_lengths_are_named():
    s = stream_of(np.zeros((100, 2)), turns_every(100, 20))
    with pytest.raises(ValueError, match="99 frames, session 'hand' 100"):
        tt.turn_onsets(np.zeros((99, 2)), s)
    with pytest.raises(ValueError, match=r"lags \(3, 49\) must be the paths' \[episodes, frames\] \(3, 50\)"):
        tt.episode_turn_onsets(np.zeros((3, 50, 2)), np.zeros((3, 49), int), FPS)
