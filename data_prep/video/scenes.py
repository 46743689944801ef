"""Synthetic 360° scenes built from real photos, with known face geometry (tests, benchmarks).

Faces are real photographs bundled with scikit-image (`skimage.data.astronaut()` and the
Labeled-Faces-in-the-Wild crops of `skimage.data.lfw_subset()`), rendered into equirectangular
frames by inverse gnomonic projection (a planar photo seen from the camera) at a chosen face
width, azimuth and elevation, optionally swaying from frame to frame and absent on some frames.
Backgrounds are a smooth gradient ('plain') or a tiled scikit-image texture ('brick', 'grass',
'gravel'). Every frame comes with its ground truth: per person the face centre direction (rad)
and the face width (rad) — the angle subtended by the Haar cascade's face box on the source
photo (the astronaut's 95-pixel box; 0.95 of an LFW crop's width).

scikit-image is a test dependency: it is imported only when a face or texture is made.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np

from data_prep.video import equirect

# LFW crops (indices into lfw_subset()[:100], the faces) the Haar cascade finds at 32, 48 and
# 100 px; the face box is ~0.95 of the crop width.
LFW_FACES = (0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 15)
LFW_BOX_FRACTION = 0.95


@dataclasses.dataclass(frozen=True)
class FaceSource:
    """A photo (h, w, 3) uint8 BGR centred on a face, the face box width as a fraction of the
    photo width, and an alpha mask (h, w) float32 in [0, 1] (1 = photo, 0 = background)."""

    name: str
    image: np.ndarray
    box_fraction: float
    alpha: np.ndarray


def _feather(h: int, w: int, edge: float) -> np.ndarray:
    """Elliptical alpha (h, w): 1 inside, fading to 0 over the outer `edge` of the radius."""
    ys, xs = np.mgrid[0:h, 0:w]
    r = np.hypot((xs + 0.5 - w / 2) / (w / 2), (ys + 0.5 - h / 2) / (h / 2))
    return np.clip((1.0 - r) / edge, 0.0, 1.0).astype(np.float32)


@functools.cache
def astronaut() -> FaceSource:
    """skimage's astronaut: square crop centred on the Haar face box (x 177, y 66, 95 px)."""
    from skimage import data

    cx, cy, side = 177 + 95 / 2, 66 + 95 / 2, 210
    x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
    rgb = np.ascontiguousarray(data.astronaut()[y0:y0 + side, x0:x0 + side])
    alpha = np.maximum(_feather(side, side, 0.15), 0.0)
    return FaceSource("astronaut", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), 95 / side, alpha)


@functools.cache
def lfw(index: int) -> FaceSource:
    """LFW face `index` (0..99), upscaled 4x (bicubic) from its 25 x 25 grey crop."""
    from skimage import data

    g = (data.lfw_subset()[index] * 255).round().astype(np.uint8)
    g = cv2.resize(g, (100, 100), interpolation=cv2.INTER_CUBIC)
    # Pad so the oval fade falls outside the face, not on the cheeks.
    g = cv2.copyMakeBorder(g, 12, 12, 12, 12, cv2.BORDER_REPLICATE)
    bgr = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    tint = np.array([0.85, 0.95, 1.1])  # a little skin tone, so colour crops are not grey
    bgr = np.clip(bgr * tint, 0, 255).astype(np.uint8)
    return FaceSource(f"lfw{index}", bgr, LFW_BOX_FRACTION * 100 / 124, _feather(124, 124, 0.12))


def face_source(name: str) -> FaceSource:
    """'astronaut' or 'lfwN' -> FaceSource."""
    if name == "astronaut":
        return astronaut()
    if name.startswith("lfw"):
        return lfw(int(name[3:]))
    raise ValueError(f"unknown face source {name!r} (astronaut or lfwN)")


@dataclasses.dataclass(frozen=True)
class Person:
    """One seated person. Angles in degrees. The face sways sinusoidally: azimuth
    `azimuth_deg + sway_deg * sin(2 pi t / period + phase)`, elevation likewise with `bob_deg`.
    `absent`: frame indices where the face is not visible (e.g. turned away)."""

    face: str
    azimuth_deg: float
    elevation_deg: float = 0.0
    face_width_deg: float = 9.0
    sway_deg: float = 0.0
    bob_deg: float = 0.0
    period_frames: float = 40.0
    phase: float = 0.0
    absent: frozenset = frozenset()

    def direction_deg(self, t: int) -> tuple[float, float]:
        s = math.sin(2 * math.pi * t / self.period_frames + self.phase)
        c = math.cos(2 * math.pi * t / self.period_frames + self.phase)
        az = (self.azimuth_deg + self.sway_deg * s + 180.0) % 360.0 - 180.0
        return az, self.elevation_deg + self.bob_deg * c


@functools.lru_cache(maxsize=8)
def _texture(name: str, width: int, height: int) -> np.ndarray:
    """A scikit-image texture tiled over the equirect frame, colour-tinted, uint8 BGR."""
    from skimage import data

    tex = getattr(data, name)()
    tex = tex if tex.ndim == 2 else cv2.cvtColor(tex, cv2.COLOR_RGB2GRAY)
    scale = max(1, height // 480)
    tex = cv2.resize(tex, (tex.shape[1] * scale, tex.shape[0] * scale))
    reps = (-(-height // tex.shape[0]), -(-width // tex.shape[1]))
    g = np.tile(tex, reps)[:height, :width].astype(np.float32)
    g = cv2.normalize(g, None, 40, 220, cv2.NORM_MINMAX)
    return np.clip(np.stack([g * 0.8, g * 0.9, g], -1), 0, 255).astype(np.uint8)


def background(width: int, height: int, kind: str = "plain") -> np.ndarray:
    """(height, width, 3) uint8 BGR: 'plain' gradient or a tiled texture (brick, grass, gravel);
    a fresh copy each call."""
    return _background(width, height, kind).copy()


@functools.lru_cache(maxsize=8)
def _background(width: int, height: int, kind: str) -> np.ndarray:
    if kind == "plain":
        vs, us = np.mgrid[0:height, 0:width]
        th, ph = equirect.pixel_to_angles(us, vs, width, height)
        base = 110 + 30 * np.sin(3 * th) + 40 * ph
        img = np.stack([base, base * 0.9 + 10, base * 0.8 + 20], -1)
        return np.clip(img, 0, 255).astype(np.uint8)
    if kind in ("brick", "grass", "gravel"):
        return _texture(kind, width, height)
    raise ValueError(f"unknown background {kind!r} (plain, brick, grass, gravel)")


def paste_local(frame: np.ndarray, src: FaceSource, theta, phi, fov_rad) -> None:
    """Render `src` as a pinhole view centred at (theta, phi) rad with horizontal FOV `fov_rad`
    into `frame` (H, W, 3) in place, alpha-blended, touching only the pixels it can cover."""
    height, width = frame.shape[:2]
    ih, iw = src.image.shape[:2]
    f = equirect.focal_length(fov_rad, iw)
    r = math.atan(math.hypot(iw / 2, ih / 2) / f) * 1.05 + 2 * math.pi / width
    v0 = max(0, int((math.pi / 2 - (phi + r)) * height / math.pi) - 1)
    v1 = min(height, int(math.ceil((math.pi / 2 - (phi - r)) * height / math.pi)) + 1)
    top = min(abs(phi) + r, math.radians(89.0))
    half = min(math.pi, r / math.cos(top))
    uc = (theta + math.pi) * width / (2 * math.pi)
    us = np.arange(int(uc - half * width / (2 * math.pi)) - 1,
                   int(uc + half * width / (2 * math.pi)) + 2) % width
    us = np.unique(us) if half >= math.pi else us
    vs = np.arange(v0, v1)
    uu, vv = np.meshgrid(us, vs)
    d = equirect.angles_to_dir(*equirect.pixel_to_angles(uu, vv, width, height))
    x, y, front = equirect.dir_to_crop_pixel(d, theta, phi, fov_rad, iw, ih)
    inside = front & (x >= -0.5) & (x <= iw - 0.5) & (y >= -0.5) & (y <= ih - 0.5)
    mx = np.where(inside, x, -10).astype(np.float32)
    my = np.where(inside, y, -10).astype(np.float32)
    warped = cv2.remap(src.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    a = cv2.remap(src.alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    a = np.where(inside, a, 0.0)[..., None]
    region = frame[vv, uu].astype(np.float32)
    frame[vv, uu] = np.clip(a * warped + (1 - a) * region + 0.5, 0, 255).astype(np.uint8)


def patch_fov(src: FaceSource, face_width_rad: float) -> float:
    """Horizontal FOV (rad) of the photo such that its face box subtends `face_width_rad`."""
    return 2 * math.atan(math.tan(face_width_rad / 2) / src.box_fraction)


@dataclasses.dataclass(frozen=True)
class Scene:
    """A synthetic recording: frame size, people, background, frames, sensor-noise level."""

    width: int
    people: tuple[Person, ...]
    frames: int = 10
    background: str = "plain"
    noise: float = 3.0
    seed: int = 0

    @property
    def height(self) -> int:
        return self.width // 2

    def truth(self, t: int):
        """Ground truth of frame t: (azimuth rad (P,), elevation rad (P,), face width rad (P,),
        present (P,) bool)."""
        d = np.array([p.direction_deg(t) for p in self.people])
        w = np.array([p.face_width_deg for p in self.people])
        present = np.array([t not in p.absent for p in self.people])
        return np.radians(d[:, 0]), np.radians(d[:, 1]), np.radians(w), present

    def render(self, t: int) -> np.ndarray:
        """Frame t, (H, W, 3) uint8 BGR."""
        fr = background(self.width, self.height, self.background)
        for p in self.people:
            if t in p.absent:
                continue
            src = face_source(p.face)
            az, el = p.direction_deg(t)
            paste_local(fr, src, math.radians(az), math.radians(el),
                        patch_fov(src, math.radians(p.face_width_deg)))
        if self.noise > 0:
            rng = np.random.default_rng(self.seed * 100003 + t)
            n = rng.normal(0.0, self.noise, fr.shape).astype(np.float32)
            fr = np.clip(fr + n, 0, 255).astype(np.uint8)
        return fr

    def write(self, path, fps: float = 10.0, fourcc: str = "MJPG") -> str:
        """Encode all frames to `path` (MJPG AVI by default); returns the path."""
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps,
                             (self.width, self.height))
        if not vw.isOpened():
            raise RuntimeError(f"cannot open a VideoWriter for {path}")
        for t in range(self.frames):
            vw.write(self.render(t))
        vw.release()
        return str(path)


def table_scene(face_width_deg: float, background: str = "plain", width: int = 1920,
                frames: int = 10, moving: bool = True, seam: bool = True,
                absent: dict | None = None, seed: int = 0) -> Scene:
    """Four people around a table, faces `face_width_deg` wide: azimuths -100, -15, 75 and
    (with `seam`) 179 (straddling ±180°) else 160; elevations -5..12°; faces astronaut and
    three LFW people; with `moving` each sways ±0.7 face widths (azimuth) and ±2° (elevation)
    over 12-18 frames. `absent`: {person index: frame indices without a face}."""
    az = [-100.0, -15.0, 75.0, 179.0 if seam else 160.0]
    el = [5.0, -5.0, 12.0, 0.0]
    names = ["astronaut", "lfw0", "lfw3", "lfw7"]
    periods = [14.0, 18.0, 12.0, 16.0]
    absent = absent or {}
    people = tuple(
        Person(names[i], az[i], el[i], face_width_deg,
               sway_deg=0.7 * face_width_deg if moving else 0.0,
               bob_deg=2.0 if moving else 0.0, period_frames=periods[i], phase=1.3 * i,
               absent=frozenset(absent.get(i, ())))
        for i in range(4))
    return Scene(width, people, frames, background, seed=seed)


def sample_indices(total: int, k: int) -> np.ndarray:
    """The frame indices `decode.sample_frames` reads: k spread evenly over `total`."""
    return np.unique(np.linspace(0, max(total - 1, 0), max(1, k)).round().astype(int))


def mean_direction(scene: Scene, person: int, frames) -> tuple[float, float]:
    """Mean face direction (azimuth, elevation) rad of a person over the given frames (present
    ones only)."""
    d = [equirect.angles_to_dir(*np.radians(scene.people[person].direction_deg(int(t))))
         for t in frames if int(t) not in scene.people[person].absent]
    th, ph = equirect.dir_to_angles(np.sum(d, axis=0))
    return float(th), float(ph)


@dataclasses.dataclass(frozen=True)
class Score:
    """How a gaze table's face columns match a scene. `seat_error_deg[p]`: angle between person
    p's mean face direction over the sampled frames and the nearest seat (nan when the seats
    do not pair one-to-one with the people); `recall[p]`: fraction of frames with p's face
    present where the table's pick for p's seat lies within half a face width of the true face
    centre; `wrong[p]`: fraction of p's picks that are not on p's face."""

    num_seats: int
    seat_error_deg: np.ndarray
    recall: np.ndarray
    wrong: np.ndarray

    @property
    def exact(self) -> bool:
        return self.num_seats == len(self.recall) and bool(np.all(np.isfinite(self.seat_error_deg)))


def score_table(scene: Scene, table, sampled_frames, stride: int = 1) -> Score:
    """Compare a video-pipeline table (with face columns) with the scene's ground truth."""
    n = len(scene.people)
    seats = equirect.angles_to_dir(np.asarray(table.seat_azimuths_rad),
                                   np.asarray(table.extra["seat_elevations_rad"]))
    truth = np.array([equirect.angles_to_dir(*mean_direction(scene, p, sampled_frames))
                      for p in range(n)])
    ang = np.degrees(equirect.angle_between(truth[:, None], seats[None]))  # [people, seats]
    owner = ang.argmin(axis=1)
    one_to_one = len(set(owner.tolist())) == n == len(seats)
    err = np.where(one_to_one, ang[np.arange(n), owner], np.nan)
    recall, wrong = np.zeros(n), np.zeros(n)
    for p in range(n):
        hit, present, picks = 0, 0, 0
        for k in range(table.num_frames):
            t = k * stride
            az, el, w, here = scene.truth(t)
            box = table.face_box[k, owner[p]]
            found = bool(np.isfinite(box[0]))
            ok = found and here[p] and equirect.angle_between(
                equirect.angles_to_dir(box[0], box[1]),
                equirect.angles_to_dir(az[p], el[p])) <= 0.5 * w[p]
            present += int(here[p])
            picks += int(found)
            hit += int(ok)
            wrong[p] += int(found and not ok)
        recall[p] = hit / max(1, present)
        wrong[p] /= max(1, picks)
    return Score(len(seats), err, recall, wrong)
