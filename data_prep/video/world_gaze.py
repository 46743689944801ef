"""Crop-frame (L2CS) gaze -> 360° world gaze, and who looks at whom.

L2CS convention (camera frame x right, y down, z forward): yaw > 0 = toward image-left,
pitch > 0 = up, (0, 0) = looking into the camera; gaze vector
    g_c = (-cos p sin y, -sin p, -cos p cos y).
For a face-centred crop at (theta_f, phi_f): g_w = R(theta_f, phi_f) diag(1, -1, 1) g_c.
World yaw/pitch are the equirect azimuth/elevation of g_w (+ right, + up). Radians throughout.
The crop-frame angles are exactly the gaze-table convention (`data_prep.gaze_table`), and the
map itself is `gaze_table.to_world` (inverse `gaze_table.from_world`).
"""
from __future__ import annotations

import numpy as np

from data_prep.gaze import table as gaze_table
from data_prep.video import equirect


def camera_gaze_vector(yaw, pitch):
    """L2CS (yaw, pitch) radians, shape S -> camera-frame unit vectors S + (3,)."""
    return gaze_table.gaze_vector_camera(np.asarray(yaw, np.float64), np.asarray(pitch, np.float64))


def crop_gaze_to_world(yaw, pitch, face_theta, face_phi):
    """Crop-frame gaze (rad) of faces at (face_theta, face_phi) (rad) -> world (yaw, pitch) rad.

    The same map as `gaze_table.to_world` (one implementation: this calls it). All inputs
    broadcast to a common shape S; NaN gaze propagates to NaN outputs.
    """
    yaw, pitch, face_theta, face_phi = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (yaw, pitch, face_theta, face_phi)))
    nan = ~(np.isfinite(yaw) & np.isfinite(pitch))
    wy, wp = gaze_table.to_world(np.where(nan, 0.0, yaw), np.where(nan, 0.0, pitch),
                                 face_theta, face_phi)
    return np.where(nan, np.nan, wy), np.where(nan, np.nan, wp)


def looked_at(gaze_yaw, gaze_pitch, seat_theta, seat_phi=None, radius: float = 1.0):
    """Index of the seat each person looks at (nearest in angle), -1 where gaze is NaN.

    gaze_yaw, gaze_pitch: (..., P) world gaze (rad) of the P seated people.
    seat_theta, seat_phi: (P,) seat directions from the camera (rad); faces at p_j = r d_j.
    Returns int array (..., P); person i never targets themself.
    """
    seat_theta = np.asarray(seat_theta, dtype=np.float64)
    seat_phi = np.zeros_like(seat_theta) if seat_phi is None else np.asarray(seat_phi, float)
    pos = radius * equirect.angles_to_dir(seat_theta, seat_phi)  # (P, 3)
    rel = pos[None, :, :] - pos[:, None, :]  # rel[i, j] = p_j - p_i
    n = np.linalg.norm(rel, axis=-1)
    n[n == 0] = 1.0
    rel_u = rel / n[..., None]
    g = equirect.angles_to_dir(np.nan_to_num(gaze_yaw), np.nan_to_num(gaze_pitch))
    cos = np.einsum("...id,ijd->...ij", g, rel_u)
    num_p = seat_theta.shape[0]
    cos = np.where(np.eye(num_p, dtype=bool), -np.inf, cos)
    target = np.argmax(cos, axis=-1)
    bad = ~(np.isfinite(gaze_yaw) & np.isfinite(gaze_pitch))
    return np.where(bad, -1, target)
