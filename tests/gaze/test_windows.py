"""Tables cut into episodes (`data_prep.gaze.windows`) and what a policy sees of them
(`ibc_jax.tasks.gaze.observation`)."""

import numpy as np
import pytest

from data_prep.gaze.windows import fill_gaps, make_episodes
from ibc_jax.tasks.gaze.design import PAPER_PROTOCOL, training_data
from ibc_jax.tasks.gaze.observation import FRAME_OBS_DIM, ObservationLayout, episode_observations
from tests.gaze.conftest import small_table

LAYOUT = ObservationLayout()


def training_pairs(eps):
    return training_data(PAPER_PROTOCOL, eps)[0]


def test_features_and_actions_by_hand():
    t = small_table(t=8, p=4)  # yaw = 0.01 t + 0.1 i, pitch = -0.02 t + 0.05 i
    eps, counts = make_episodes(t, stride=2, length=4)
    assert counts["candidates"] == 3 and counts["kept"] == 3
    assert eps.start.tolist() == [0, 2, 4]
    obs = episode_observations(eps)
    assert obs.shape == (3, 4, FRAME_OBS_DIM)
    o = obs[1, 0]  # episode starting at frame 2, its first frame
    get = lambda field: LAYOUT.get(o, field)
    assert [LAYOUT.slice(f) for f in ("gaze", "velocity", "goal", "participants", "mask")] == [
        slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 16), slice(16, 21)]
    np.testing.assert_allclose(get("gaze"), [0.02, -0.04])               # facilitator gaze
    np.testing.assert_allclose(get("velocity"), [0.01 * 30, -0.02 * 30])
    np.testing.assert_allclose(get("goal"), [0.05, -0.10])               # goal = frame 5
    np.testing.assert_allclose(get("participants"),                       # 4 people: padded
                               [0.12, 0.01, 0.22, 0.06, 0.32, 0.11, 0, 0, 0, 0])
    np.testing.assert_allclose(get("mask"), [1, 1, 1, 0, 0])
    np.testing.assert_allclose(eps.actions, np.tile([0.01, -0.02], (3, 3, 1)), atol=1e-12)


def test_first_frame_velocity_is_zero():
    eps, _ = make_episodes(small_table(t=8), stride=2, length=4)
    np.testing.assert_allclose(eps.vel[0, 0], [0.0, 0.0])
    np.testing.assert_allclose(eps.vel[0, 1], [0.3, -0.6])


def test_training_pairs_history_tiled():
    eps, _ = make_episodes(small_table(t=8), stride=4, length=4)
    pairs = training_pairs(eps)
    obs = episode_observations(eps)
    assert pairs["observation"].shape == (2 * 3, 2 * FRAME_OBS_DIM)
    first = pairs["observation"][0]
    np.testing.assert_allclose(first, np.concatenate([obs[0, 0], obs[0, 0]]), atol=1e-6)
    np.testing.assert_allclose(pairs["observation"][1], np.concatenate([obs[0, 0], obs[0, 1]]),
                               atol=1e-6)
    np.testing.assert_allclose(pairs["action"][1], [0.01, -0.02], atol=1e-6)


def test_fill_gaps():
    v = np.arange(12.0)
    valid = np.ones(12, bool)
    valid[[2, 3]] = False        # short gap: interpolated
    valid[6:10] = False          # long gap (4 > max_gap 3): kept invalid
    valid[0] = False             # edge gap: kept invalid
    filled, usable = fill_gaps(np.where(valid, v, np.nan), valid, max_gap=3)
    np.testing.assert_allclose(filled[[2, 3]], [2.0, 3.0])
    assert usable.tolist() == [False, True, True, True, True, True, False, False, False, False,
                               True, True]


def test_gap_handling_drops_and_counts():
    t = small_table(t=20, p=4)
    t.valid[5, 2] = False                 # short: interpolated
    t.valid[12:19, 1] = False             # long: episodes touching it dropped
    t.yaw[~t.valid] = np.nan
    t.pitch[~t.valid] = np.nan
    eps, counts = make_episodes(t, stride=1, length=4, max_gap=5)
    assert counts["interpolated_frames"] == 1 and counts["long_gap_frames"] == 7
    # Episodes may not touch frames 12..18, nor start at 19 (velocity needs frame 18).
    assert eps.start.tolist() == list(range(0, 9))
    assert counts["dropped"] == counts["candidates"] - 9
    np.testing.assert_allclose(eps.participants[5, 0, 1], [0.01 * 5 + 0.2, -0.1 + 0.1], atol=1e-12)


def _with_long_gap(person, frames, t=30):
    table = small_table(t=t, p=4)
    table.valid[frames, person] = False
    table.yaw[~table.valid] = np.nan
    table.pitch[~table.valid] = np.nan
    return table


def test_lenient_rule_keeps_episodes_and_flags_missing_participants():
    """A participant missing for 10 frames (> max_gap): the paper rule drops every episode that
    touches the gap; the lenient rule keeps them, zeroes that participant on those frames and
    flags it 0 in those frames' mask (the observation's m values), others untouched."""
    table = _with_long_gap(2, slice(10, 20))
    paper, pc = make_episodes(table, stride=1, length=4)
    lenient, lc = make_episodes(table, stride=1, length=4, require_participants=False)
    assert pc["candidates"] == lc["candidates"] == 27
    assert paper.start.tolist() == list(range(0, 7)) + list(range(21, 27))
    assert lc["kept"] == 27 and lc["dropped"] == 0 and pc["masked_participant_frames"] == 0
    assert set(lc) == set(pc)
    e = lenient.take(np.flatnonzero(lenient.start == 9))  # frames 9..12; gap from frame 10
    obs = episode_observations(e)[0]
    # person 2 is participant slot 1 (facilitator 0 is not a participant).
    mask = LAYOUT.get(obs, "mask")
    slot1 = LAYOUT.get(obs, "participants").reshape(4, 5, 2)[:, 1]
    np.testing.assert_allclose(mask[:, 1], [1, 0, 0, 0])
    np.testing.assert_allclose(slot1[1:], 0.0)
    np.testing.assert_allclose(slot1[0], [0.01 * 9 + 0.2, -0.02 * 9 + 0.1], atol=1e-12)
    np.testing.assert_allclose(mask[:, [0, 2]], 1.0)        # the other participants: present
    np.testing.assert_allclose(mask[:, 3:], 0.0)            # padding
    # masked frames: (frames 10..19 of person 2) counted once per kept episode they fall in.
    assert lc["masked_participant_frames"] == sum(
        len(set(range(s, s + 4)) & set(range(10, 20))) for s in range(27))
    # Where nobody is missing both rules give the same observations.
    both = np.intersect1d(paper.start, lenient.start)
    np.testing.assert_array_equal(
        episode_observations(paper.take(np.isin(paper.start, both))),
        episode_observations(lenient.take(np.isin(lenient.start, both))))


def test_lenient_rule_still_drops_on_the_facilitators_long_gap():
    table = _with_long_gap(0, slice(10, 20))   # person 0 is the facilitator
    eps, counts = make_episodes(table, stride=1, length=4, require_participants=False)
    paper, _ = make_episodes(table, stride=1, length=4)
    assert eps.start.tolist() == paper.start.tolist() == list(range(0, 7)) + list(range(21, 27))
    assert counts["masked_participant_frames"] == 0


def test_per_frame_mask_survives_take_and_concatenate():
    table = _with_long_gap(3, slice(2, 9), t=12)
    eps, _ = make_episodes(table, stride=2, length=4, require_participants=False)
    both = type(eps).concatenate([eps.take([0, 1]), eps.take([2])])
    np.testing.assert_array_equal(both.frame_mask, eps.frame_mask[:3])
    assert both.frame_mask[1, :, 2].tolist() == [0, 0, 0, 0]   # frames 2..5, person 3 missing
    # Episodes without a per-frame mask (e.g. read back from shards) use `mask` on every frame.
    old = type(eps)(**{k: getattr(eps, k) for k in ("fac", "vel", "participants", "mask",
                                                      "session", "facilitator_type", "start",
                                                      "fps")})
    assert old.valid is None and (old.frame_mask == eps.mask[:, None, :]).all()
    mixed = type(eps).concatenate([old.take([0]), eps.take([1])])
    assert mixed.frame_mask.shape == (2, 4, 5)


def test_eighty_percent_coverage_keeps_most_episodes_with_the_lenient_rule():
    """80 % coverage as real detection gives it (the facilitator's face flickers out for 1-2
    frames, participants turn away for 7-14): >= 70 % of the candidate episodes survive the
    lenient rule; the paper rule keeps few (the video version: tests/data_prep)."""
    t = small_table(t=300, p=4)
    rng = np.random.default_rng(0)
    for person, runs in ((0, [1, 2] * 6), (1, [10, 14, 12, 9, 11, 12]), (2, [12, 12, 14, 13, 9]),
                         (3, [9, 8, 7, 12, 14, 10, 11])):
        for n in runs:
            s = int(rng.integers(0, 300 - n))
            t.valid[s:s + n, person] = False
    assert 0.75 <= t.valid.mean() <= 0.85
    lenient, lc = make_episodes(t, require_participants=False)
    paper, pc = make_episodes(t)
    assert lc["candidates"] == pc["candidates"] == 26
    assert lc["kept"] >= 0.7 * lc["candidates"] and pc["kept"] <= 0.3 * pc["candidates"]


def _moving_table(t=60):
    """Four people; participant 2 walks from seat azimuth 180° to 120° over the table (its face
    columns follow it), the others sit still at their seats. The facilitator (person 0) looks at
    person 2's face on every frame, following it; person 2 speaks throughout."""
    import dataclasses

    from ibc_jax.geometry import look_at_angles

    table = small_table(t=t, p=4)
    seats = np.deg2rad([0.0, 90.0, 180.0, -90.0])
    az = np.broadcast_to(seats, (t, 4)).copy()
    az[:, 2] = np.deg2rad(np.linspace(180.0, 120.0, t))
    el = np.zeros((t, 4))
    box = np.stack([az, el, np.full((t, 4), 0.13)], -1)
    toward = look_at_angles(az, el)[:, 0, 2]                # [T, 2]: 0 looking at 2's face
    yaw, pitch = table.yaw.copy(), table.pitch.copy()
    yaw[:, 0], pitch[:, 0] = toward[:, 0], toward[:, 1]
    speaking = np.zeros((t, 4), bool)
    speaking[:, 2] = True
    return dataclasses.replace(table, yaw=yaw, pitch=pitch, seat_azimuths_rad=seats,
                               face_box=box, face_score=np.ones((t, 4)),
                               speaking=speaking).validate("moving")


def test_face_directions_follow_people_who_move():
    """`Episodes.faces` comes from the table's per-frame face directions: a participant who
    walks from 180° to 120° is where the recording saw it, not at its seat."""
    from data_prep.gaze.windows import participant_faces
    from ibc_jax.geometry import look_at_angles

    table = _moving_table()
    faces = participant_faces(table)                               # [T, 5, 2]
    az = table.face_box[..., 0]
    expected = look_at_angles(az, np.zeros_like(az))[:, 0, 1:]    # 0 toward 1, 2, 3
    np.testing.assert_allclose(faces[:, :3], expected, atol=1e-12)
    np.testing.assert_allclose(faces[:, 3:], 0.0)
    # Person 2 (slot 1) moves: its direction changes over the table; the seated ones do not.
    assert np.ptp(faces[:, 1, 0]) > 0.4 and np.ptp(faces[:, 0, 0]) < 1e-12
    # A table without face columns: the seats (at the camera's height).
    import dataclasses

    seated = participant_faces(dataclasses.replace(table, face_box=None, face_score=None))
    np.testing.assert_allclose(seated, np.broadcast_to(seated[0], seated.shape))
    np.testing.assert_allclose(seated[0, :3], look_at_angles(table.seat_azimuths_rad)[0, 1:],
                               atol=1e-12)
    eps, _ = make_episodes(table, stride=10)
    np.testing.assert_allclose(eps.faces, faces[eps.start[:, None] + np.arange(50)])


def test_looks_at_speaker_follows_the_recording_on_moving_faces():
    """The facilitator follows a walking speaker with its gaze: scored against the recorded
    face directions it looks at the speaker on every frame; against the seats (where the
    speaker is no longer) it would look at nobody for most of the episode."""
    import dataclasses

    from data_prep.gaze.windows import participant_faces
    from ibc_jax.tasks.gaze import evaluation, metrics

    table = _moving_table()
    eps, _ = make_episodes(table, stride=10)
    row = evaluation.score(eps.fac, eps)              # the human's own trajectory
    assert row["speaker_gaze_human"] == 1.0 and row["speaker_gaze"] == 1.0
    seats = participant_faces(dataclasses.replace(table, face_box=None, face_score=None))
    at_seats = metrics.speaker_gaze_fraction(eps.fac, seats[eps.start[:, None] + np.arange(50)],
                                             eps.mask, eps.speaking[:, :, 1:])
    assert at_seats < 0.5
@pytest.mark.parametrize("kwargs, field", [
    (dict(stride=0), "stride"), (dict(stride=-2), "stride"), (dict(stride=1.5), "stride"),
    (dict(max_gap=-3), "max_gap"), (dict(length=1), "length"), (dict(length=-1), "length"),
])
def test_bad_settings_are_user_errors_naming_the_field(kwargs, field):
    from ibc_jax.errors import UserError

    with pytest.raises(UserError, match=rf"^{field} \(.*\) must be an integer >= "):
        make_episodes(small_table(t=8), **kwargs)


def test_faces_above_the_camera_use_the_sidecars_seat_elevations():
    """A table without face columns (e.g. imported from OpenFace) whose sidecar gives the seats'
    elevations: the faces are looked at there, not at the camera's height."""
    import dataclasses

    from data_prep.gaze.windows import participant_faces
    from ibc_jax.geometry import look_at_angles

    table = small_table(t=5, p=4)
    el = np.radians([15.0, 15.0, 15.0, 15.0])
    raised = dataclasses.replace(table, extra={"seat_elevations_rad": el.tolist()})
    faces = participant_faces(raised)
    expected = look_at_angles(table.seat_azimuths_rad, el)[0, 1:]
    np.testing.assert_allclose(faces[:, :3], np.broadcast_to(expected, (5, 3, 2)), atol=1e-12)
    flat = participant_faces(table)
    assert np.abs(faces[..., 1] - flat[..., 1]).max() > 0.05   # pitch toward the raised faces
