"""Seat discovery rules (clusters by direction, persistence, same-track join, too-close drop),
seat neighbourhood gating and frame-to-frame tracking, the seats file discovery writes."""
import json
import math

import numpy as np
import pytest

from data_prep.video import equirect as eq
from data_prep.video import seat_discovery, seat_faces, seats

D = math.radians


def _det(rows):
    """rows of (azimuth deg, elevation deg, width deg, score, frame) -> Detections."""
    a = np.array(rows, float).reshape(-1, 5)
    return seat_discovery.Detections(np.radians(a[:, 0]), np.radians(a[:, 1]), np.radians(a[:, 2]),
                            a[:, 3], a[:, 4].astype(int))


def _az_deg(found):
    return [round(math.degrees(f.theta), 1) for f in found]


def test_persistence_drops_rare_clusters():
    rows = [(0, 0, 9, 1, f) for f in range(8)]          # a face in every frame
    rows += [(90, 0, 9, 1, 3)]                          # a flash: 1 of 8 frames
    rows += [(-120, 5, 9, 1, f) for f in (1, 4, 6)]     # 3 of 8 frames: kept at 30 %
    found = seat_discovery.find_seats(_det(rows), 8, min_fraction=0.3)
    assert _az_deg(found) == [-120.0, 0.0]
    assert [f.coverage for f in found] == [3 / 8, 1.0]


def test_false_positive_below_a_face_is_dropped_not_merged():
    """A detection 12° below a 9° face on half the frames (seen together with the face, closer
    than two faces can be): dropped; the seat keeps the face's elevation (issue 13: clustering by
    azimuth alone moved it from -5° to -18°)."""
    rows = [(30, -5, 9, 1, f) for f in range(8)] + [(30, -17, 8, 0.8, f) for f in range(0, 8, 2)]
    found = seat_discovery.find_seats(_det(rows), 8)
    assert len(found) == 1
    assert math.degrees(found[0].phi) == pytest.approx(-5.0, abs=0.3)


def test_same_track_clusters_join():
    """One person whose detections alternate between two places 16° apart (never both on one
    frame; closer than two faces can be) is one seat, between them, not one seat of half the
    coverage; two people 20° apart, seen together, stay two."""
    rows = [(0 if f % 2 else 16, 0, 12, 1, f) for f in range(8)]
    found = seat_discovery.find_seats(_det(rows), 8)
    assert len(found) == 1 and math.degrees(found[0].theta) == pytest.approx(8.0, abs=0.5)
    assert found[0].coverage == 1.0
    rows = [(0, 0, 12, 1, f) for f in range(8)] + [(20, 0, 12, 1, f) for f in range(8)]
    assert _az_deg(seat_discovery.find_seats(_det(rows), 8)) == [0.0, 20.0]


def test_clusters_use_elevation_and_wrap_at_the_seam():
    rows = [(100, 25, 8, 1, f) for f in range(4)] + [(100, -5, 8, 1, f) for f in range(4)]
    rows += [(179 if f % 2 else -179, 0, 8, 1, f) for f in range(4)]
    found = seat_discovery.find_seats(_det(rows), 4)
    assert len(found) == 3
    seam = [f for f in found if abs(math.degrees(f.theta)) > 170]
    assert len(seam) == 1
    assert abs(abs(math.degrees(seam[0].theta)) - 180) < 1.0
    assert sorted(round(math.degrees(f.phi)) for f in found if f not in seam) == [-5, 25]


def test_seat_view_neighbourhood_stops_halfway_to_the_next_seat():
    v = seat_faces.seat_views([0.0, D(15)], [0.0, 0.0], [D(9), D(9)], 1920, D(75))
    assert v[0].radius == pytest.approx(D(7.5))
    lone = seat_faces.seat_views([0.0, D(120)], [0.0, 0.0], [D(6), None], 1920, D(75))
    assert lone[0].radius == pytest.approx(D(12)) and lone[0].size_range is not None
    # The crop puts an expected face at ~FACE_PX pixels.
    lo, hi = lone[0].size_range
    assert lo < seat_faces.FACE_PX < hi
    assert lone[1].face_width is None and lone[1].size_range is None and lone[1].fov == D(75)


def _cands(view, rows):
    """rows of (azimuth deg, elevation deg, width deg, score) -> gated Candidates."""
    a = np.array(rows, float).reshape(-1, 4)
    th, ph, w, sc = np.radians(a[:, 0]), np.radians(a[:, 1]), np.radians(a[:, 2]), a[:, 3]
    d = eq.angle_between(eq.angles_to_dir(th, ph), eq.angles_to_dir(view.theta, view.phi))
    ok = (sc >= seat_faces.MIN_SCORE) & (d <= view.radius)
    ok &= (w >= seat_faces.SIZE_RANGE[0] * view.face_width)
    ok &= (w <= seat_faces.SIZE_RANGE[1] * view.face_width)
    return seat_faces.Candidates(np.zeros((len(a), 4)), th, ph, w, sc, ok)


def test_gates_and_tracking():
    view = seat_faces.seat_views([0.0, D(60)], [0.0, 0.0], [D(9), D(9)], 1920, D(75))[0]
    tr = seat_faces.SeatTracker(view)
    # Out of the neighbourhood (25° > 18°), wrong size, weak: nothing is picked.
    assert tr.pick(_cands(view, [(25, 0, 9, 1), (2, 0, 25, 1), (1, 0, 9, 0.2)])) is None
    p = tr.pick(_cands(view, [(3, 1, 9, 0.9)]))
    assert p.track == 0 and math.degrees(p.theta) == pytest.approx(3.0)
    # The face moved 4° (< 1 face width): same track, preferred over a stronger box far away.
    p = tr.pick(_cands(view, [(-12, 0, 9, 1.0), (7, 1, 9, 0.6)]))
    assert p.track == 0 and math.degrees(p.theta) == pytest.approx(7.0)
    # Only a box 17° away from the last pick: a jump, so a new track.
    p = tr.pick(_cands(view, [(-10, 0, 9, 1.0)]))
    assert p.track == 1
    # A lost track: after COAST_FRAMES empty frames the seat centre is the reference again.
    for _ in range(seat_faces.COAST_FRAMES + 1):
        assert tr.pick(_cands(view, [])) is None
    p = tr.pick(_cands(view, [(-10, 0, 9, 0.6), (2, 0, 9, 0.6)]))
    assert math.degrees(p.theta) == pytest.approx(2.0) and p.track == 2


def test_seats_file_face_width_round_trip_and_errors(tmp_path):
    s = seats.Seats((0.0, D(100)), (D(5), 0.0), 1, ("a", "b"), "teacher", (D(9), D(20)))
    p = tmp_path / "s.json"
    seats.save_seats_json(s, p, coverage=[1.0, 0.75])
    d = json.loads(p.read_text())
    assert d["seats"][1] == {"azimuth_deg": 100.0, "elevation_deg": 0.0, "face_width_deg": 20.0,
                             "name": "b", "coverage": 0.75}
    back = seats.load_seats_json(p)
    np.testing.assert_allclose(back.face_widths_rad, s.face_widths_rad)
    assert (back.facilitator, back.facilitator_type) == (1, "teacher")
    d["seats"][0]["face_width_deg"] = 0.1
    p.write_text(json.dumps(d))
    with pytest.raises(seats.SeatsError, match=r"seats\[0\]\.face_width_deg must be in \[1, 90\]"):
        seats.load_seats_json(p)
    # Without face widths: unknown (the pipeline calibrates them).
    p.write_text(json.dumps({"azimuths_deg": [0, 90]}))
    assert seats.load_seats_json(p).face_width(1) is None


def test_a_small_false_positive_inside_a_big_face_cluster_does_not_move_it():
    """A 6° box 15° from a 20° face (within one face width, another size), on some frames: not
    part of the face's cluster, so the seat centre stays on the face; and a second box of the
    face's size on one frame counts once (a face appears once per frame)."""
    rows = [(80, 12, 20, 1, f) for f in range(4)] + [(65, -2, 6, 0.6, f) for f in (1, 2)]
    rows += [(84, 12, 19, 0.7, 2)]
    found = seat_discovery.find_seats(_det(rows), 4, min_fraction=0.75)
    assert len(found) == 1
    assert math.degrees(found[0].theta) == pytest.approx(80.0, abs=0.01)
    assert math.degrees(found[0].phi) == pytest.approx(12.0, abs=0.01)
