"""Equirect geometry and crop-frame -> world gaze (`gaze_table.to_world`, `ibc_jax.geometry`)."""
import numpy as np
import pytest

from data_prep.gaze import table as gt
from data_prep.video import equirect as eq
from ibc_jax import geometry

W, H = 512, 256


def test_known_pixels():
    u = np.array([-0.5, W / 2 - 0.5, W - 0.5])
    v = np.array([-0.5, H / 2 - 0.5, H - 0.5])
    th, ph = eq.pixel_to_angles(u, v, W, H)
    np.testing.assert_allclose(th, [-np.pi, 0.0, np.pi], atol=1e-12)
    np.testing.assert_allclose(ph, [np.pi / 2, 0.0, -np.pi / 2], atol=1e-12)
    # pixel (0, 0) centre: theta = 2pi*0.5/W - pi.
    th, ph = eq.pixel_to_angles(0, 0, W, H)
    assert th == pytest.approx(np.pi / W - np.pi)
    assert ph == pytest.approx(np.pi / 2 - np.pi * 0.5 / H)


def test_pixel_angle_direction_round_trip():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, W - 1, 200)
    v = rng.uniform(0, H - 1, 200)
    th, ph = eq.pixel_to_angles(u, v, W, H)
    d = eq.angles_to_dir(th, ph)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    th2, ph2 = eq.dir_to_angles(d)
    u2, v2 = eq.angles_to_pixel(th2, ph2, W, H)
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)


def test_known_directions():
    d = eq.angles_to_dir(np.array([0, np.pi / 2, -np.pi / 2, 0.3]), np.array([0, 0, 0, np.pi / 2]))
    np.testing.assert_allclose(d, [[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_view_rotation_and_crop_centre():
    th0, ph0 = np.deg2rad(130.0), np.deg2rad(-25.0)
    R = eq.view_rotation(th0, ph0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], eq.angles_to_dir(th0, ph0), atol=1e-12)
    w, h, fov = 64, 48, np.deg2rad(60)
    d = eq.crop_pixel_to_dir(w / 2 - 0.5, h / 2 - 0.5, th0, ph0, fov, w, h)
    np.testing.assert_allclose(eq.dir_to_angles(d), (th0, ph0), atol=1e-12)
    # Right-edge pixel centre is (w/2 - 0.5)/f to the right: angle atan((w/2-0.5)/f) in-plane.
    f = (w / 2) / np.tan(fov / 2)
    d0 = eq.crop_pixel_to_dir(w - 1, h / 2 - 0.5, 0.0, 0.0, fov, w, h)
    assert eq.dir_to_angles(d0)[0] == pytest.approx(np.arctan((w / 2 - 0.5) / f))
    # crop pixel -> dir -> crop pixel round trip
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    x2, y2, front = eq.dir_to_crop_pixel(eq.crop_pixel_to_dir(xs, ys, th0, ph0, fov, w, h),
                                         th0, ph0, fov, w, h)
    assert front.all()
    np.testing.assert_allclose(x2, xs, atol=1e-9)
    np.testing.assert_allclose(y2, ys, atol=1e-9)


def _smooth_frame():
    vs, us = np.mgrid[0:H, 0:W]
    th, ph = eq.pixel_to_angles(us, vs, W, H)
    return (100 + 60 * np.sin(th) + 40 * ph).astype(np.float32)


def test_crop_matches_analytic_and_wraps_seam():
    frame = _smooth_frame()
    w = h = 96
    fov = np.deg2rad(70)
    crop = eq.perspective_crop(frame[..., None].repeat(3, -1), np.pi, 0.1, fov, w, h)[..., 0]
    ys, xs = np.mgrid[0:h, 0:w]
    th, ph = eq.dir_to_angles(eq.crop_pixel_to_dir(xs, ys, np.pi, 0.1, fov, w, h))
    expected = 100 + 60 * np.sin(th) + 40 * ph
    # Left half of the crop comes from the right image edge (theta near +pi, sin > 0 small)
    # and the right half from the left edge: both sides present and continuous.
    assert (th[:, : w // 2 - 2] > 0).all() and (th[:, w // 2 + 2:] < 0).all()
    np.testing.assert_allclose(crop, expected, atol=0.6)
    # No jump across the seam: neighbouring columns in the middle differ by a small step.
    step = np.abs(np.diff(crop[h // 2], axis=0))
    assert step.max() < 2.0


def test_seam_sampling_without_wrap_would_fail():
    # Sanity that the test above can fail: zeroing the edge columns breaks it.
    frame = _smooth_frame()
    frame[:, :3] = 0
    crop = eq.perspective_crop(frame[..., None].repeat(3, -1), np.pi, 0.0, np.deg2rad(70), 96, 96)
    assert np.abs(np.diff(crop[48, :, 0])).max() > 20


def test_face_at_100_20_looking_into_camera_maps_back():
    yw, pw = gt.to_world(0.0, 0.0, np.deg2rad(100), np.deg2rad(20))
    assert np.rad2deg(yw) == pytest.approx(-80.0, abs=1e-9)
    assert np.rad2deg(pw) == pytest.approx(-20.0, abs=1e-9)


def test_crop_gaze_axes():
    # Face straight ahead (az 0): gaze yaw +90° (toward image-left) -> world azimuth -90°.
    yw, pw = gt.to_world(np.deg2rad([90.0, 0.0]), np.deg2rad([0.0, 30.0]), 0.0, 0.0)
    np.testing.assert_allclose(np.rad2deg(yw[0]), -90.0, atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(pw[0]), 0.0, atol=1e-9)
    # Pitch +30 (up) while facing the camera: world points back (az ±180) and up 30°.
    assert abs(np.rad2deg(yw[1])) == pytest.approx(180.0, abs=1e-9)
    assert np.rad2deg(pw[1]) == pytest.approx(30.0, abs=1e-9)
    # NaN propagates.
    yn, pn = gt.to_world(np.nan, 0.0, 0.0, 0.0)
    assert np.isnan(yn) and np.isnan(pn)


def test_crop_gaze_matches_matrix_formula():
    rng = np.random.default_rng(1)
    y, p = rng.uniform(-1.5, 1.5, 20), rng.uniform(-0.8, 0.8, 20)
    tf, pf = rng.uniform(-3, 3, 20), rng.uniform(-0.5, 0.5, 20)
    yw, pw = gt.to_world(y, p, tf, pf)
    for i in range(20):
        gc = np.array([-np.cos(p[i]) * np.sin(y[i]), -np.sin(p[i]), -np.cos(p[i]) * np.cos(y[i])])
        g = eq.rot_y(tf[i]) @ eq.rot_x(pf[i]) @ np.diag([1, -1, 1]) @ gc
        assert yw[i] == pytest.approx(np.arctan2(g[0], g[2]), abs=1e-9)
        assert pw[i] == pytest.approx(np.arcsin(g[1]), abs=1e-9)


def test_from_world_inverts_to_world():
    rng = np.random.default_rng(2)
    y, p = rng.uniform(-1.5, 1.5, 50), rng.uniform(-1.2, 1.2, 50)
    tf, pf = rng.uniform(-3, 3, 50), rng.uniform(-0.6, 0.6, 50)
    yw, pw = gt.to_world(y, p, tf, pf)
    y2, p2 = gt.from_world(yw, pw, tf, pf)
    np.testing.assert_allclose(y2, y, atol=1e-9)
    np.testing.assert_allclose(p2, p, atol=1e-9)
    # Broadcasting: one face direction for many gaze angles.
    yw1, pw1 = gt.to_world(y, p, tf[0], pf[0])
    assert yw1.shape == (50,)
    np.testing.assert_allclose(gt.to_world(y[3], p[3], tf[0], pf[0]), (yw1[3], pw1[3]), atol=1e-12)


def test_batched_rotations_match_single():
    th, ph = np.deg2rad([10.0, -120.0]), np.deg2rad([5.0, -30.0])
    r = geometry.view_rotation(th, ph)
    assert r.shape == (2, 3, 3)
    for i in range(2):
        np.testing.assert_allclose(r[i], geometry.rot_y(th[i]) @ geometry.rot_x(ph[i]), atol=1e-12)
        np.testing.assert_allclose(r[i] @ [0, 0, 1], eq.angles_to_dir(th[i], ph[i]), atol=1e-12)
    assert geometry.angle_between(eq.angles_to_dir(0.0, 0.0), eq.angles_to_dir(0.3, 0.0)) == \
        pytest.approx(0.3)


def test_who_looks_at_whom_on_a_table():
    """`data_prep.gaze.stats.who_looks_at_whom` (the one looked-at rule, applied to every person
    of a table): person i looks at j when i's face-relative gaze is within `LOOK_TOLERANCE` of
    the direction of j's face (faces on a circle around the camera); nobody (-1) otherwise or
    on invalid rows."""
    from data_prep.gaze.stats import who_looks_at_whom as looked_at
    from ibc_jax.geometry import look_at_angles

    seats = np.deg2rad([0.0, 90.0, 180.0, -90.0])
    target = look_at_angles(seats)  # [P, P, 2] face-relative angles of i looking at j
    yaw = np.array([[target[0, 1, 0], target[1, 3, 0], 0.0, target[3, 2, 0] + 0.5]])
    pitch = np.array([[target[0, 1, 1], target[1, 3, 1], 0.0, target[3, 2, 1]]])
    valid = np.array([[True, True, False, True]])
    table = gt.GazeTable(yaw=yaw, pitch=pitch, valid=valid, confidence=np.ones((1, 4)), fps=30.0,
                         facilitator_person=0, facilitator_type="teacher",
                         seat_azimuths_rad=seats)
    assert looked_at(table).tolist() == [[1, 3, -1, -1]]
