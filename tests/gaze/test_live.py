"""The live facilitator's tick (`ibc_jax.tasks.gaze.live`): the executor, the head frame, the
rules (`rules`) and the whole-session measures (`session_metrics`), against hand computations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.tasks.gaze import live, rules
from ibc_jax.tasks.gaze import session_metrics as sm
from ibc_jax.tasks.gaze.primitives import ShiftTiming, min_jerk
from tests.gaze.live_helpers import FPS, A, B, constant, feature_rows, run, stream_of


def test_the_executor_commits_to_a_minimum_jerk_shift_and_lands():
    cfg = live.LiveConfig()
    out = run(constant(B), A, 40, cfg)
    frames = ShiftTiming().frames(np.linalg.norm(B - A), FPS)      # 0.25 + 0.22 * 0.71 s
    k = np.arange(40)
    expected = A + (B - A) * min_jerk(np.clip(k / frames, 0, 1))[:, None]
    np.testing.assert_allclose(out["pos"], expected, atol=1e-5)
    assert out["launched"].sum() == 1 and out["launched"][0]
    assert out["shifting"][:int(np.ceil(frames))].all() and not out["shifting"][-1]
    np.testing.assert_allclose(out["target"][1:], np.broadcast_to(B, (39, 2)), atol=1e-6)
    # A proposal within launch_rad of the fixation moves nothing (left to the eyes).
    still = run(constant(A + 0.1), A, 20, cfg)
    np.testing.assert_allclose(still["pos"], np.broadcast_to(A, (20, 2)), atol=1e-6)
    assert not still["launched"].any()


def test_no_new_shift_before_the_minimum_dwell():
    """A selector that flips between A and B every frame: after each landing the head stays
    at least min_dwell_s before the next shift."""
    flip = live.Selector(init=lambda key, feat: jnp.zeros((), jnp.int32),
                         propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B),
                                                                 jnp.asarray(A)), c + 1))
    cfg = live.LiveConfig(min_dwell_s=0.5)
    out = run(flip, A, 150, cfg)
    landings = np.flatnonzero(out["shifting"][:-1] & ~out["shifting"][1:]) + 1
    launches = np.flatnonzero(out["launched"])
    assert len(launches) >= 3
    for land in landings:
        nxt = launches[launches >= land]
        if len(nxt):
            assert nxt[0] - land >= 0.5 * FPS - 1


def _stream_with_a_speaker(t=120, change=30):
    faces = np.zeros((t, 5, 2))
    faces[:, 0], faces[:, 1] = [0.4, 0.0], [-0.4, 0.0]
    present = np.zeros((t, 5))
    present[:, :2] = 1
    speaking = np.zeros((t, 6))
    speaking[:change, 1] = 1              # participant 0 talks, then participant 1
    speaking[change:, 2] = 1
    return stream_of(np.broadcast_to([0.4, 0.0], (t, 2)), speaking, faces, present)


def test_the_speaker_rules_turn_to_the_new_speaker_after_their_reaction():
    s = _stream_with_a_speaker()
    params = rules.RuleParams(away=jnp.array([0.0, -0.3]), away_fraction=jnp.float32(0.2),
                              dwell_s=jnp.array([1.0]), reaction_s=0.3, fps=FPS)
    cfg = live.LiveConfig()
    for name in ("current_speaker", "last_speaker"):
        out = live.session_runner(cfg, rules.rule_selector(name))(params, s, jax.random.key(0))
        launch = np.flatnonzero(out["launched"])
        assert launch.tolist() == [30 + 9], name     # 0.3 s after participant 1 started
        np.testing.assert_allclose(out["pos"][-1], [-0.4, 0.0], atol=1e-5)
    silent = dataclasses.replace(s, speaking=np.zeros_like(s.speaking))
    away = live.session_runner(cfg, rules.rule_selector("current_speaker"))(
        params, silent, jax.random.key(0))
    np.testing.assert_allclose(away["pos"][-1], [0.0, -0.3], atol=1e-5)   # nobody: away
    hold = live.session_runner(cfg, rules.rule_selector("last_speaker"))(
        params, silent, jax.random.key(0))
    np.testing.assert_allclose(hold["pos"][-1], [0.4, 0.0], atol=1e-5)    # nobody: hold


def test_random_dwell_draws_its_dwell_times():
    s = _stream_with_a_speaker(t=600)
    params = rules.RuleParams(away=jnp.array([0.0, -0.3]), away_fraction=jnp.float32(0.0),
                              dwell_s=jnp.array([0.5]), reaction_s=0.3, fps=FPS)
    out = live.session_runner(live.LiveConfig(), rules.rule_selector("random_dwell"))(
        params, s, jax.random.key(1))
    targets = {tuple(round(float(v), 3) for v in x) for x in out["target"]}
    assert targets <= {(0.4, 0.0), (-0.4, 0.0)} and len(targets) == 2
    assert 5 <= out["launched"].sum() <= 20      # a new draw every 0.5 s, half of them stay


def test_session_figures_by_hand():
    """Speaker 0 talks on frames 0–59, speaker 1 from 60; the gaze turns to speaker 1 with a
    0.4-s minimum-jerk shift starting at frame 75."""
    t = 180
    s = _stream_with_a_speaker(t=t, change=60)
    traj = np.broadcast_to([0.4, 0.0], (t, 2)).copy()
    tau = np.clip((np.arange(t) - 75) / 12, 0, 1)
    traj = traj + (np.array([-0.4, 0.0]) - traj) * min_jerk(tau)[:, None]
    fig = sm.session_figures(traj, s)
    reach = np.flatnonzero(np.linalg.norm(traj - [-0.4, 0.0], axis=-1) <= 0.25)[0]
    assert fig["turn_latency_median_s"] == pytest.approx((reach - 60) / FPS)
    assert fig["turns"] == 1 and fig["turns_missed"] == 0
    looking = np.linalg.norm(traj - [0.4, 0.0], axis=-1) <= 0.25
    on_speaker = np.where(np.arange(t) < 60, looking, ~looking & (np.arange(t) >= reach))
    assert fig["speaker_gaze"] == pytest.approx(on_speaker.mean(), abs=1 / t)
    assert fig["shifts_per_min"] == pytest.approx(1 / (t / FPS / 60))
    assert fig["shift_amplitude_median_rad"] == pytest.approx(0.8, abs=0.01)
    # Turns start on frames 0 and 60: the one onset lies in the 60 frames of their first
    # seconds, of 180 counted: lift (1 / 60) / (1 / 180) = 3.
    assert fig["turn_onset_lift"] == pytest.approx(3.0)
    cmp = sm.compare(fig, sm.session_figures(traj, s))
    assert cmp["amplitude_w1_rad"] == 0 and cmp["latency_w1_s"] == 0
    assert np.isnan(cmp["dwell_w1_s"])  # both fixations touch the ends: no whole dwell


def test_a_shift_needs_confirm_frames_agreeing_proposals():
    """Stray proposals (B on every third frame, the current fixation otherwise) start a shift
    at once with `confirm_frames` = 1 and never with 2; a target proposed on two frames in a
    row is launched on the second."""
    stray = live.Selector(init=lambda key, feat: jnp.zeros((), jnp.int32),
                          propose=lambda c, feat, key: (jnp.where(c % 3 == 0, jnp.asarray(B),
                                                                  jnp.asarray(A)), c + 1))
    once = run(stray, A, 30, live.LiveConfig(confirm_frames=1))
    assert once["launched"][0]
    twice = run(stray, A, 30, live.LiveConfig(confirm_frames=2))
    assert not twice["launched"].any()
    steady = run(constant(B), A, 10, live.LiveConfig(confirm_frames=2))
    assert np.flatnonzero(steady["launched"]).tolist() == [1]


def test_the_head_frame_sees_each_present_face_from_the_head_and_round_trips_the_labels():
    rng = np.random.default_rng(0)
    gaze, faces = rng.uniform(-1, 1, (4, 2)), rng.uniform(-1.5, 1.5, (4, 5, 2))
    present = np.array([[1, 1, 0, 1, 0]] * 4, np.float32)
    feat = feature_rows(gaze, faces, present)
    seen = live.head_frame(feat)
    rel = live.LIVE_LAYOUT.get(seen, "faces").reshape(4, 5, 2)
    np.testing.assert_allclose(rel[:, [0, 1, 3]], faces[:, [0, 1, 3]] - gaze[:, None], atol=1e-6)
    assert (rel[:, [2, 4]] == 0).all()
    other = [n for n, _ in live.LIVE_LAYOUT.fields if n != "faces"]
    for name in other:                                   # everything else as it was
        np.testing.assert_array_equal(live.LIVE_LAYOUT.get(seen, name),
                                      live.LIVE_LAYOUT.get(feat, name))
    np.testing.assert_allclose(np.asarray(live.head_frame(jnp.asarray(feat))), seen, atol=1e-6)
    labels = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
    cfg = live.LiveConfig(target="hazard", where_frame="head")
    inputs, targets = live.where_pairs(cfg, feat, labels)
    np.testing.assert_allclose(targets + gaze, labels, atol=1e-6)
    np.testing.assert_array_equal(inputs, seen)
    world = live.where_pairs(live.LiveConfig(target="hazard"), feat, labels)
    assert world[0] is feat and world[1] is labels
    with pytest.raises(ValueError, match="where_frame"):
        live.LiveConfig(where_frame="robot")
