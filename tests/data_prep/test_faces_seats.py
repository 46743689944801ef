"""Haar detection on synthetic 360° frames with a real face, seat discovery, seats JSON."""
import json
import math

import numpy as np
import pytest
from skimage import data

from data_prep.video import equirect as eq
from data_prep.video import faces, seat_discovery, seats
from tests.data_prep import synth

W, H = 512, 256
AZ = [-100.0, -10.0, 80.0, 175.0]
EL = [0.0, 10.0, 20.0, -5.0]


def _angdiff_deg(a, b):
    return np.rad2deg(np.abs(eq.wrap_angle(np.asarray(a) - np.asarray(b))))


@pytest.fixture(scope="module")
def detector():
    return faces.HaarDetector()


@pytest.fixture(scope="module")
def frames():
    return [synth.frame_with_faces(W, H, AZ, EL, seed=s) for s in (1, 2)]


def test_haar_finds_astronaut_face(detector):
    import cv2
    boxes, scores = detector(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))
    assert len(boxes) == 1
    x, y, w, h = boxes[0]
    # Inside the face region rows 0-220, cols 140-330.
    assert 140 <= x and x + w <= 330 and 0 <= y and y + h <= 220 and w > 60
    assert 0 < scores[0] <= 1


def test_no_faces_in_background(detector):
    assert len(seat_discovery.detect_faces_360(synth.background(W, H, 3), detector)[0]) == 0


def test_discover_seats_finds_known_azimuths(detector, frames):
    s, found = seat_discovery.discover_seats(frames, detector)
    assert s.num == 4 and [f.coverage for f in found] == [1.0] * 4
    assert np.all(_angdiff_deg(s.azimuths_rad, np.deg2rad(AZ)) < 3.0)
    assert np.all(np.abs(np.rad2deg(s.elevations_rad) - EL) < 3.0)
    assert s.facilitator == 0 and s.role(0) == "facilitator" and s.role(2) == "participant"


def test_seat_across_seam(detector):
    fr = synth.frame_with_faces(W, H, [-178.0, 60.0], seed=4)
    s, _ = seat_discovery.discover_seats([fr], detector)
    assert s.num == 2
    d = _angdiff_deg(s.azimuths_rad, np.deg2rad([60.0, -178.0]))
    d2 = _angdiff_deg(s.azimuths_rad, np.deg2rad([-178.0, 60.0]))
    assert min(d.max(), d2.max()) < 4.0


@pytest.mark.parametrize("k", range(4))
def test_seat_crop_is_centred_on_face(detector, frames, k):
    fov = math.radians(75)
    size = 192
    # Start from a seat guess 8° off; the detected face centre is the true face direction.
    th0, ph0 = math.radians(AZ[k] + 8), math.radians(EL[k] - 4)
    crop = eq.perspective_crop(frames[0], th0, ph0, fov, size, size)
    boxes, scores = detector(crop)
    assert len(boxes) == 1
    i = 0
    th, ph, width = faces.box_to_angles(boxes[i], th0, ph0, fov, size, size)
    assert _angdiff_deg(th, math.radians(AZ[k])) < 3.0
    assert abs(math.degrees(ph) - EL[k]) < 3.0
    # Face box spans about 95/200 of the 60° patch -> ~ 28°.
    assert 18 < math.degrees(width) < 40
    # Re-crop centred on the face: the face is now at the crop centre (within a few px).
    crop2 = eq.perspective_crop(frames[0], th, ph, fov, size, size)
    b2, s2 = detector(crop2)
    assert len(b2) == 1
    cx, cy = b2[0, 0] + b2[0, 2] / 2, b2[0, 1] + b2[0, 3] / 2
    assert abs(cx - size / 2) < 6 and abs(cy - size / 2) < 6


def test_seats_json_round_trip(tmp_path):
    p = tmp_path / "seats.json"
    p.write_text(json.dumps({"seats": [{"azimuth_deg": -90, "name": "robot"},
                                       {"azimuth_deg": 190, "elevation_deg": 5}],
                             "facilitator": 0, "facilitator_type": "robot"}))
    s = seats.load_seats_json(p)
    np.testing.assert_allclose(np.rad2deg(s.azimuths_rad), [-90, -170])
    np.testing.assert_allclose(np.rad2deg(s.elevations_rad), [0, 5])
    assert s.names == ("robot", "person1") and s.facilitator_type == "robot"
    q = tmp_path / "again.json"
    seats.save_seats_json(s, q)
    assert seats.load_seats_json(q) == s
    p.write_text(json.dumps({"azimuths_deg": [0, 120, -120], "facilitator": 2}))
    s = seats.load_seats_json(p)
    assert s.num == 3 and s.facilitator == 2 and s.elevations_rad == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("content, match", [
    ({"seats": [{"azimuth_deg": "east"}]}, r"seats\[0\]\.azimuth_deg.*'east'"),
    ({"seats": [{"elevation": 3}]}, r"seats\[0\] needs an 'azimuth_deg'"),
    ({"azimuths_deg": [0, 90], "facilitator": 5}, r"'facilitator'.*\[0, 2\).*5"),
    ({"azimuths_deg": [0], "elevations_deg": [95]}, r"elevation 95"),
    ({"people": []}, r"needs a 'seats' list"),
])
def test_seats_json_errors(tmp_path, content, match):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(content))
    with pytest.raises(ValueError, match=match) as e:
        seats.load_seats_json(p)
    assert "bad.json" in str(e.value)


def test_seats_json_not_json(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{nope")
    with pytest.raises(ValueError, match="x.json.*invalid JSON"):
        seats.load_seats_json(p)


def test_detector_factory_errors(tmp_path):
    with pytest.raises(faces.DetectorError, match=r"missing\.onnx.*user-supplied ONNX"):
        faces.make_detector("yunet", str(tmp_path / "missing.onnx"))
    with pytest.raises(ValueError, match="'haar' or 'yunet'.*'dlib'"):
        faces.make_detector("dlib")
    assert isinstance(faces.make_detector("haar"), faces.HaarDetector)


@pytest.mark.parametrize("azimuths, pair", [
    ([-15, -15, 75, 179], ("seat 0 (person0) at azimuth -15.000°",
                           "seat 1 (person1) at azimuth -15.000°")),
    ([-15.001, -15, 75, 179], ("seat 0 (person0) at azimuth -15.001°",
                               "seat 1 (person1) at azimuth -15.000°")),
    ([-100, 75, 179, -179], ("seat 2 (person2) at azimuth 179.000°",
                             "seat 3 (person3) at azimuth -179.000°")),  # across the seam
])
def test_seats_closer_than_two_faces_are_refused_naming_both(azimuths, pair):
    with pytest.raises(seats.SeatsError) as info:
        seats.seats_from_dict({"azimuths_deg": azimuths}, "s.json")
    message = str(info.value)
    assert message.startswith(f"s.json: {pair[0]} and {pair[1]} are ")
    assert "closer than two faces can be (4.2° = 1.5 face widths)" in message


def test_the_minimum_separation_follows_the_face_width():
    from data_prep.video import seat_faces

    # Unknown widths: 1.5 x the smallest face a 75° seat crop finds (24 of 640 px).
    floor = seats.MIN_FACE_GAP * seat_faces.smallest_face(math.radians(75))
    assert math.degrees(floor) == pytest.approx(1.5 * 24 / 640 * 75)
    assert seats.seats_from_dict({"azimuths_deg": [-15, -10, 75]}).num == 3  # 5° > 4.2°
    nine = lambda az: {"seats": [{"azimuth_deg": a, "face_width_deg": 9} for a in az]}
    assert seats.seats_from_dict(nine([-15, 0, 75])).num == 3  # 15° >= 13.5°
    with pytest.raises(seats.SeatsError, match=r"are 10\.000° apart, .*\(13\.5° = 1\.5 face"):
        seats.seats_from_dict(nine([-15, -5, 75]))
    # Elevation counts: one azimuth, faces one above the other.
    assert seats.seats_from_dict({"azimuths_deg": [0, 0], "elevations_deg": [-20, 20]}).num == 2
