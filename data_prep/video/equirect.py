"""Equirectangular (360°) geometry.

Conventions (see docs/video.md):
  * Frame is W x H pixels (W = 2H). Pixel (u, v): u column, v row, pixel centres at +0.5.
  * Azimuth theta in [-pi, pi), + to the right (image centre column = 0).
    Elevation phi in [-pi/2, pi/2], + up.
  * World axes: x right, y up, z toward the image-centre column.
    Direction d = (cos phi sin theta, sin phi, cos phi cos theta).
  * A perspective (gnomonic) crop centred at (theta0, phi0) with horizontal FOV F and output
    w x h has focal f = (w/2)/tan(F/2); its pixel (x, y) looks along
    d = R_y(theta0) R_x(phi0) ((x + 0.5 - w/2)/f, -(y + 0.5 - h/2)/f, 1).

All angles are radians; all functions are pure and vectorised over leading dims (NumPy).
Directions and rotations come from `ibc_jax.geometry` (re-exported here).
"""
from __future__ import annotations

import cv2
import numpy as np

from ibc_jax.geometry import (  # noqa: F401  (the direction maths lives there)
    TWO_PI,
    angle_between,
    angles_to_dir,
    dir_to_angles,
    rot_x,
    rot_y,
    view_rotation,
    wrap_angle,
)


def pixel_to_angles(u, v, width: int, height: int):
    """Pixel coordinates (any shape, pixels) -> (theta, phi) in radians."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    theta = TWO_PI * (u + 0.5) / width - np.pi
    phi = np.pi / 2 - np.pi * (v + 0.5) / height
    return theta, phi


def angles_to_pixel(theta, phi, width: int, height: int):
    """(theta, phi) radians -> continuous pixel coordinates (u, v); u wrapped to [-0.5, W-0.5)."""
    theta = wrap_angle(theta)
    phi = np.asarray(phi, dtype=np.float64)
    u = (theta + np.pi) * width / TWO_PI - 0.5
    v = (np.pi / 2 - phi) * height / np.pi - 0.5
    return u, v


def focal_length(fov_rad: float, out_w: int) -> float:
    """Gnomonic focal length in pixels for horizontal FOV (rad) and output width (px)."""
    if not 0 < fov_rad < np.pi:
        raise ValueError(f"fov must be in (0, pi) rad, got {fov_rad}")
    return (out_w / 2.0) / np.tan(fov_rad / 2.0)


def crop_pixel_to_dir(x, y, theta0, phi0, fov_rad, out_w: int, out_h: int):
    """Crop pixel coords (x, y) (pixels, any shape) -> world unit directions (..., 3)."""
    f = focal_length(fov_rad, out_w)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = np.stack([(x + 0.5 - out_w / 2.0) / f, -(y + 0.5 - out_h / 2.0) / f, np.ones_like(x)], -1)
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    return r @ view_rotation(theta0, phi0).T


def dir_to_crop_pixel(d, theta0, phi0, fov_rad, out_w: int, out_h: int):
    """World directions (..., 3) -> crop pixel coords (x, y) and a mask of points in front."""
    f = focal_length(fov_rad, out_w)
    r = np.asarray(d, dtype=np.float64) @ view_rotation(theta0, phi0)  # R^T d
    front = r[..., 2] > 1e-9
    z = np.where(front, r[..., 2], 1.0)
    x = r[..., 0] / z * f + out_w / 2.0 - 0.5
    y = -r[..., 1] / z * f + out_h / 2.0 - 0.5
    return x, y, front


def crop_maps(width: int, height: int, theta0, phi0, fov_rad, out_w: int, out_h: int):
    """cv2.remap maps (out_h, out_w) float32 into a frame padded by `pad_wrap`.

    Columns are wrapped modulo W (seam at ±180°) and shifted by the 1-pixel wrap pad.
    """
    ys, xs = np.mgrid[0:out_h, 0:out_w]
    d = crop_pixel_to_dir(xs, ys, theta0, phi0, fov_rad, out_w, out_h)
    theta, phi = dir_to_angles(d)
    u, v = angles_to_pixel(theta, phi, width, height)
    u = np.mod(u, width) + 1.0  # +1: the left wrap column of pad_wrap
    return u.astype(np.float32), v.astype(np.float32)


def pad_wrap(frame: np.ndarray) -> np.ndarray:
    """Pad an equirect frame (H, W, C) by one wrapped column each side -> (H, W + 2, C)."""
    return cv2.copyMakeBorder(frame, 0, 0, 1, 1, cv2.BORDER_WRAP)


def remap_padded(padded: np.ndarray, maps) -> np.ndarray:
    """Sample a `pad_wrap`-ed frame with maps from `crop_maps` (bilinear)."""
    return cv2.remap(padded, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def perspective_crop(frame: np.ndarray, theta0, phi0, fov_rad, out_w: int, out_h: int):
    """Gnomonic crop of an equirect frame (H, W, C) at (theta0, phi0) -> (out_h, out_w, C)."""
    h, w = frame.shape[:2]
    if w != 2 * h:
        raise ValueError(f"equirect frame must have W = 2H, got {w}x{h}")
    maps = crop_maps(w, h, theta0, phi0, fov_rad, out_w, out_h)
    return remap_padded(pad_wrap(frame), maps)


def native_crop_width(frame_width: int, fov_rad: float) -> int:
    """Crop width (px) whose centre resolution matches the equirect (W/2pi px per rad)."""
    return max(16, int(round(2.0 * np.tan(fov_rad / 2.0) * frame_width / TWO_PI)))


def paste_perspective(frame: np.ndarray, image: np.ndarray, theta0, phi0, fov_rad) -> np.ndarray:
    """Render a planar image into an equirect frame by inverse gnomonic projection.

    The image (h, w, C) is placed as a pinhole view centred at (theta0, phi0) with horizontal
    FOV `fov_rad`; every equirect pixel whose ray hits it is replaced. Returns a new frame.
    Used to synthesise realistic test/benchmark 360° frames.
    """
    H, W = frame.shape[:2]
    ih, iw = image.shape[:2]
    vs, us = np.mgrid[0:H, 0:W]
    d = angles_to_dir(*pixel_to_angles(us, vs, W, H))
    x, y, front = dir_to_crop_pixel(d, theta0, phi0, fov_rad, iw, ih)
    inside = front & (x >= -0.5) & (x <= iw - 0.5) & (y >= -0.5) & (y <= ih - 0.5)
    warped = cv2.remap(image, np.where(inside, x, -10).astype(np.float32),
                       np.where(inside, y, -10).astype(np.float32), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
    out = frame.copy()
    out[inside] = warped[inside]
    return out
