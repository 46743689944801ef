"""Directions around the 360° camera: the one home of the angle / direction / rotation maths.

World axes: x right, y up, z toward the equirect image's centre column. A direction with
azimuth theta (+ = right, [-pi, pi)) and elevation phi (+ = up, [-pi/2, pi/2]) is
    d = (cos phi sin theta, sin phi, cos phi cos theta).
A camera looking at (theta, phi) (x right, y up, z forward) maps to the world by
    R(theta, phi) = R_y(theta) R_x(phi).
The L2CS gaze angles (yaw > 0 toward the image-left of the face-centred view, pitch > 0 up,
(0, 0) = looking into the camera) are, in that camera's y-down frame,
    g_c = (-cos p sin y, -sin p, -cos p cos y).

All angles are radians; every function is pure NumPy and broadcasts over leading dims.
`data_prep.video.equirect` (pixels, crops) and `data_prep.gaze.table` (`to_world`,
`from_world`) are written with these.
"""
from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Angles (rad, any shape) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % TWO_PI - np.pi


def angles_to_dir(theta, phi):
    """(azimuth, elevation) rad, broadcast shape S -> unit directions S + (3,)."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, np.float64), np.asarray(phi, np.float64))
    c = np.cos(phi)
    return np.stack([c * np.sin(theta), np.sin(phi), c * np.cos(theta)], axis=-1)


def dir_to_angles(d):
    """Directions (..., 3) (need not be unit; not zero) -> (azimuth, elevation) rad, each (...)."""
    d = np.asarray(d, dtype=np.float64)
    n = np.linalg.norm(d, axis=-1)
    if np.any(n == 0):
        raise ValueError("dir_to_angles: zero-length direction vector")
    return np.arctan2(d[..., 0], d[..., 2]), np.arcsin(np.clip(d[..., 1] / n, -1.0, 1.0))


def angle_between(d1, d2):
    """Angle (rad, [0, pi]) between unit directions d1 (..., 3) and d2 (..., 3)."""
    cos = np.sum(np.asarray(d1, np.float64) * np.asarray(d2, np.float64), axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def rot_y(theta):
    """Rotation about world y (up) by azimuth theta (rad), (..., 3, 3): +z toward +x for
    theta > 0."""
    theta = np.asarray(theta, np.float64)
    c, s = np.cos(theta), np.sin(theta)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1),
                     np.stack([-s, zero, c], -1)], -2)


def rot_x(phi):
    """Rotation about world x by elevation phi (rad), (..., 3, 3): +z toward +y for phi > 0."""
    phi = np.asarray(phi, np.float64)
    c, s = np.cos(phi), np.sin(phi)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, s], -1),
                     np.stack([zero, -s, c], -1)], -2)


def view_rotation(theta, phi):
    """R_y(theta) R_x(phi), (..., 3, 3): a camera looking at (theta, phi) rad (x right, y up,
    z forward) -> world."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, np.float64), np.asarray(phi, np.float64))
    return rot_y(theta) @ rot_x(phi)


def gaze_vector_camera(yaw, pitch):
    """L2CS gaze angles (rad, shape S) -> unit vectors S + (3,) in the face-centred camera frame
    (x right, y down, z forward)."""
    yaw, pitch = np.broadcast_arrays(np.asarray(yaw, np.float64), np.asarray(pitch, np.float64))
    return np.stack([-np.cos(pitch) * np.sin(yaw), -np.sin(pitch),
                     -np.cos(pitch) * np.cos(yaw)], -1)


Y_DOWN_TO_UP = np.array([1.0, -1.0, 1.0])  # diag(1, -1, 1): the camera's y-down frame -> y-up


def camera_gaze_to_world(yaw, pitch, face_azimuth, face_elevation):
    """L2CS gaze (rad) of a face seen at (azimuth, elevation) (rad) -> world unit direction
    (..., 3): g_w = R(az, el) diag(1, -1, 1) g_c. Inputs broadcast."""
    g = gaze_vector_camera(yaw, pitch) * Y_DOWN_TO_UP
    r = view_rotation(face_azimuth, face_elevation)
    g, r = np.broadcast_arrays(g[..., None, :], r)
    return np.sum(r * g, axis=-1)


def world_to_camera_gaze(direction, face_azimuth, face_elevation):
    """Inverse of `camera_gaze_to_world`: world direction (..., 3) -> L2CS (yaw, pitch) rad."""
    r = view_rotation(face_azimuth, face_elevation)
    d = np.asarray(direction, np.float64)
    r, d = np.broadcast_arrays(r, d[..., :, None])
    g = np.sum(r * d, axis=-2) * Y_DOWN_TO_UP  # R^T d
    return np.arctan2(-g[..., 0], -g[..., 2]), np.arcsin(np.clip(-g[..., 1], -1.0, 1.0))


def look_at_angles(face_azimuth, face_elevation=None, radius: float = 1.0):
    """`[..., P, P, 2]`: the gaze-table (yaw, pitch) (rad; relative to the line face → camera,
    `world_to_camera_gaze`) with which face i looks at face j, for P faces seen from the camera
    at `face_azimuth [..., P]`, `face_elevation [..., P]` (rad; default 0), all at one distance
    `radius` from it (it cancels). The diagonal (i looking at itself) is 0."""
    az = np.asarray(face_azimuth, np.float64)
    el = np.zeros_like(az) if face_elevation is None else np.broadcast_to(
        np.asarray(face_elevation, np.float64), az.shape)
    pos = radius * angles_to_dir(az, el)                                    # [..., P, 3]
    d = pos[..., None, :, :] - pos[..., :, None, :]                         # [..., i, j, 3]
    p = az.shape[-1]
    eye = np.eye(p, dtype=bool)
    d = np.where(eye[..., None], np.array([0.0, 0.0, 1.0]), d)  # i = j: any direction, zeroed
    world_az, world_el = dir_to_angles(d)
    yaw, pitch = world_to_camera_gaze(angles_to_dir(world_az, world_el),
                                      az[..., :, None], el[..., :, None])
    out = np.stack([yaw, pitch], -1)
    return np.where(eye[..., None], 0.0, out)


def look_from(origin_azimuth, origin_elevation, azimuth, elevation, radius: float = 1.0):
    """`[..., 2]`: the gaze-table (yaw, pitch) (rad) with which a face seen from the camera at
    (`origin_azimuth`, `origin_elevation`) looks at faces at (`azimuth`, `elevation`) (rad,
    broadcast; all at one distance `radius` from the camera) — one row of `look_at_angles`,
    with the same arithmetic. A face where the origin is (no direction) gives (0, 0)."""
    az, el = np.broadcast_arrays(np.asarray(azimuth, np.float64),
                                 np.asarray(elevation, np.float64))
    oaz, oel = np.broadcast_arrays(np.asarray(origin_azimuth, np.float64),
                                   np.asarray(origin_elevation, np.float64))
    d = radius * angles_to_dir(az, el) - radius * angles_to_dir(oaz, oel)
    same = np.linalg.norm(d, axis=-1) == 0
    d = np.where(same[..., None], np.array([0.0, 0.0, 1.0]), d)
    world_az, world_el = dir_to_angles(d)
    yaw, pitch = world_to_camera_gaze(angles_to_dir(world_az, world_el), oaz, oel)
    return np.where(same[..., None], 0.0, np.stack([yaw, pitch], -1))
