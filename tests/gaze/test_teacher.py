"""What the live facilitator learns from the human (`ibc_jax.tasks.gaze.teacher`): the
features with the human's gaze as the head, and the labels of every target, against hand
computations."""

import numpy as np

from ibc_jax.tasks.gaze import live, teacher
from ibc_jax.tasks.gaze.primitives import min_jerk
from tests.gaze.live_helpers import FPS, A, B, constant, one_shift, run, stream_of, two_shifts


def test_fixation_targets_are_the_landing_point_lookahead_frames_ahead():
    fac = one_shift()
    labels = teacher.fixation_targets(stream_of(fac), lookahead_frames=3)
    # The shift's extent starts a frame or two before frame 30 (slow start): from a few frames
    # before that, the label is B; before, A.
    switch = np.flatnonzero(np.linalg.norm(labels - B, axis=-1) < 1e-9)[0]
    assert 24 <= switch <= 28
    np.testing.assert_allclose(labels[:switch], np.broadcast_to(A, (switch, 2)), atol=1e-9)
    np.testing.assert_allclose(labels[switch:], np.broadcast_to(B, (80 - switch, 2)), atol=1e-9)


def test_teacher_features_timers_by_hand():
    t = 40
    speaking = np.zeros((t, 6))
    speaking[10:, 2] = 1          # participant slot 1 (seat index 2) starts talking at frame 10
    fac = one_shift(t=t, onset=20, frames=10)
    feats = teacher.teacher_features(live.LiveConfig(clip_s=1.0), stream_of(fac, speaking))
    get = lambda name: live.LIVE_LAYOUT.get(feats, name)
    since = get("since_change")[:, 2]
    np.testing.assert_allclose(since[:10], 1.0)          # nothing has happened yet: full
    assert since[10] == 0.0
    np.testing.assert_allclose(since[11:20], np.arange(1, 10) / FPS, atol=1e-6)
    np.testing.assert_allclose(get("since_turn")[:, 0], since, atol=1e-6)
    np.testing.assert_allclose(get("gaze"), fac, atol=1e-6)
    shift = get("since_shift")[:, 0]
    fast = np.linalg.norm(np.diff(fac, axis=0), axis=-1) * FPS > 0.5
    assert (shift[1:][fast] == 0).all() and shift[-1] > 0
    assert feats.shape == (t, live.LIVE_LAYOUT.dim) == (t, 51)


def test_face_distance_is_the_heads_distance_to_each_present_face():
    t = 10
    faces = np.zeros((t, 5, 2))
    faces[:, 0], faces[:, 1], faces[:, 2] = [0.3, -0.1], [-1.0, 0.2], [2.0, 0.0]
    present = np.zeros((t, 5))
    present[:, :2] = 1                       # the third face is given but nobody sits there
    fac = np.broadcast_to(A, (t, 2))         # A = the first face: distance 0
    feats = teacher.teacher_features(live.LiveConfig(), stream_of(fac, faces=faces,
                                                               present=present))
    d = live.LIVE_LAYOUT.get(feats, "face_distance")
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(d[:, 1], np.hypot(1.3, 0.3), atol=1e-6)
    np.testing.assert_allclose(d[:, 2:], live.FAR_RAD, atol=1e-6)


def test_next_fixation_labels_by_hand():
    """Two shifts (A → B at 30, B → A at 70): on fixation A the label is B and the seconds to
    the first onset; on B, A and the seconds to the second; inside a shift and after the last
    one nothing is usable."""
    t = 120
    tau1 = np.clip((np.arange(t) - 30) / 10, 0, 1)
    tau2 = np.clip((np.arange(t) - 70) / 10, 0, 1)
    fac = A + (B - A) * min_jerk(tau1)[:, None] + (A - B) * min_jerk(tau2)[:, None]
    cfg = live.LiveConfig(target="next_fixation", onset_scale_s=0.1)
    labels, usable = teacher.training_targets(cfg, stream_of(fac))
    assert labels.shape == (t, 3) and cfg.act_dim == 3
    first_on = np.flatnonzero(~usable)[0]                 # the first shift's extent starts
    assert 27 <= first_on <= 30
    np.testing.assert_allclose(labels[:first_on, :2], np.broadcast_to(B, (first_on, 2)),
                               atol=1e-9)
    onset_s = cfg.onset_scale_s * np.sinh(labels[:first_on, 2])
    np.testing.assert_allclose(onset_s, (first_on - np.arange(first_on)) / FPS, atol=1e-9)
    on_b = np.flatnonzero(usable[first_on:])[0] + first_on
    np.testing.assert_allclose(labels[on_b:on_b + 20, :2], np.broadcast_to(A, (20, 2)),
                               atol=1e-9)
    assert not usable[80:].any()                          # no shift after the second
    # An onset proposal is due within a frame: launched; later: held.
    out = run(constant([B[0], B[1], cfg.encode_onset(0.5)]), A, 10, cfg)
    assert not out["launched"].any()
    out = run(constant([B[0], B[1], cfg.encode_onset(0.01)]), A, 10, cfg)
    assert out["launched"][0]


def test_hazard_labels_by_hand():
    """*When*: 1 on the last fixation frame before each shift, 0 on the other fixation
    frames, nothing inside a shift; *where*: the next fixation's landing point on the last
    `where_frames` fixation frames before each shift, nothing elsewhere."""
    stream = stream_of(two_shifts())
    on, off, _, _ = teacher._fixations(stream)
    assert len(on) == 2
    starts, usable = teacher.shift_starts(stream)
    assert starts.shape == (120, 1)
    np.testing.assert_array_equal(np.flatnonzero(starts[:, 0]), on - 1)
    inside = np.zeros(120, bool)
    for a, b in zip(on, off, strict=True):
        inside[a:b] = True
    np.testing.assert_array_equal(usable, ~inside)
    assert usable[on - 1].all()
    cfg = live.LiveConfig(target="hazard", where_frames=3)
    labels, usable = teacher.training_targets(cfg, stream)
    assert labels.shape == (120, 2) and cfg.act_dim == 2 and cfg.proposal_dim == 3
    expected = np.zeros(120, bool)
    for a in on:
        expected[a - 3:a] = True
    np.testing.assert_array_equal(usable, expected)
    np.testing.assert_allclose(labels[on[0] - 3:on[0]], np.broadcast_to(B, (3, 2)), atol=1e-9)
    np.testing.assert_allclose(labels[on[1] - 3:on[1]], np.broadcast_to(A, (3, 2)), atol=1e-9)
