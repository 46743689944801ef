"""Pictures of particle episodes with OpenCV (no display needed).

The first two coordinates are drawn (a 1-D task is drawn on the horizontal axis). First goal
green, second goal blue, agent path red; as the original's green-then-blue task.
"""

from __future__ import annotations

import numpy as np

GREEN, BLUE, RED, GREY = (40, 170, 40), (40, 80, 220), (220, 40, 40), (200, 200, 200)


def _to_px(points: np.ndarray, size: int) -> np.ndarray:
    points = np.asarray(points, np.float64)
    if points.shape[-1] == 1:
        points = np.concatenate([points, np.full_like(points, 0.5)], axis=-1)
    xy = points[..., :2]
    margin = 0.05 * size
    px = margin + xy * (size - 2 * margin)
    px[..., 1] = size - px[..., 1]  # y up
    return np.round(px).astype(np.int32)


def draw(pos_history: np.ndarray, first_goal: np.ndarray, second_goal: np.ndarray,
         size: int = 256, goal_radius: float = 0.05) -> np.ndarray:
    """RGB image `[size, size, 3]` uint8 of an agent path `[T, N]` and the two goals `[N]`."""
    import cv2

    img = np.full((size, size, 3), 255, np.uint8)
    margin = int(0.05 * size)
    cv2.rectangle(img, (margin, margin), (size - margin, size - margin), GREY, 1)
    radius = max(2, int(goal_radius * (size - 2 * margin)))
    for goal, color in ((first_goal, GREEN), (second_goal, BLUE)):
        cv2.circle(img, tuple(int(v) for v in _to_px(goal, size)), radius, color, -1)
    path = _to_px(np.asarray(pos_history), size)
    if len(path) > 1:
        cv2.polylines(img, [path.reshape(-1, 1, 2)], False, RED, 1, lineType=cv2.LINE_AA)
    if len(path):
        cv2.circle(img, tuple(int(v) for v in path[-1]), 4, RED, -1)
    return img


def write_png(path: str, images: list[np.ndarray]) -> None:
    """Tiles `images` side by side into one PNG, written atomically (`ibc_jax.io`)."""
    import cv2

    from ibc_jax.io import atomic_write

    ok, png = cv2.imencode(".png", cv2.cvtColor(np.concatenate(images, axis=1), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {path}")
    atomic_write(path, lambda f: f.write(png.tobytes()), binary=True)
