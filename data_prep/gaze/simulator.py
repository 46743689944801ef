"""A seeded multiparty-session simulator: the embedded default corpus of the gaze task.

P people (4 or 6) sit on a circle around a 360° camera; seat 0 is the facilitator. The model
(parameters in `SimConfig` / `STYLES`, documented in docs/gaze.md):

1. Turn-taking: speaker turns with log-normal durations; the facilitator holds the floor with a
   style-dependent probability, otherwise a random participant speaks.
2. Gaze events per person: dwell segments with log-normal durations, split again shortly after
   every turn change (listeners re-orient to the new speaker). Each segment gets a target drawn
   from the person's state at its start: a listener looks at the speaker, at another person or
   away (down); a speaker looks at one of the listeners (addressing / scanning) or away. The
   facilitator's probabilities, dwell times and "away" target (notes, sheet music, instrument)
   depend on the style (teacher, music teacher, musician).
3. Rendering, vectorised over all frames: every shift follows a minimum-jerk profile
   x(τ) = A (10τ³ − 15τ⁴ + 6τ⁵) with duration T = t0 + k·amplitude (≈ 0.3–0.6 s for 20–90°),
   plus small head sway (sum of slow sinusoids) and estimator noise.
4. Detection dropouts: short (1–5 frames) and occasional long gaps, marked invalid.

Everything is generated with NumPy arrays (event sequences, then searchsorted + vectorised
minimum-jerk interpolation); there is no Python loop over frames.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re

import numpy as np

from data_prep.gaze.table import GazeTable, meta_path, write_table
from ibc_jax.errors import UserError
from ibc_jax.geometry import look_at_angles
from ibc_jax.io import atomic_json, check_writable, lock, remove_litter
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH


@dataclasses.dataclass(frozen=True)
class Style:
    """Facilitator behaviour. Probabilities are per dwell segment; angles in radians."""

    speak_share: float  # probability that a new turn is the facilitator's
    turn_median_s: float  # median duration of the facilitator's turns
    look_listener_speaking: float  # P(look at a participant | facilitator speaks)
    look_speaker_listening: float  # P(look at the speaker | a participant speaks)
    dwell_median_s: float
    away_pitch: float  # where "away" is: notes / sheet music / instrument
    away_yaw: float


STYLES = {
    # Teacher: talks most, scans the class with short dwells, glances down at notes.
    "teacher": Style(0.50, 4.0, 0.80, 0.80, 1.1, -0.35, 0.0),
    # Music teacher: between the two.
    "music_teacher": Style(0.40, 3.5, 0.60, 0.75, 1.6, -0.50, 0.15),
    # Musician: often plays (looks at the instrument), long dwells, addresses less.
    "musician": Style(0.35, 5.0, 0.35, 0.65, 2.2, -0.60, 0.30),
}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    num_people: int = 6
    num_frames: int = 30_000
    fps: float = 30.0
    facilitator_type: str = "teacher"
    seat_radius_m: float = 1.2
    # Participants' turn-taking and gaze (Argyle & Cook 1976; Kendon 1967; Vertegaal 2001).
    turn_median_s: float = 3.0
    turn_sigma: float = 0.6
    look_speaker_listening: float = 0.90
    look_other_listening: float = 0.06
    look_listener_speaking: float = 0.30
    dwell_median_s: float = 1.8
    dwell_sigma: float = 0.55
    reorient_prob: float = 0.9  # listeners re-orient after a turn change ...
    reorient_latency_s: tuple = (0.2, 0.8)  # ... this long after it (uniform)
    min_segment_s: float = 0.5
    # Head shifts: duration = shift_t0 + shift_k * amplitude (s, rad), capped by the dwell.
    shift_t0_s: float = 0.25
    shift_k_s_per_rad: float = 0.22
    target_jitter: tuple = (0.03, 0.02)  # yaw, pitch std of where on a person one looks
    away_yaw_std: float = 0.25
    away_pitch_mean: float = -0.40
    sway_amplitude: float = 0.006
    noise_std: float = 0.003
    # Dropouts: starts per second per person; short (geometric, mean ~2 frames) or long.
    dropout_rate_hz: float = 0.05
    dropout_long_fraction: float = 0.2
    dropout_long_median_frames: float = 20.0

    def __post_init__(self):
        if self.num_people < 2:
            raise ValueError(f"num_people must be >= 2, got {self.num_people}")
        if self.facilitator_type not in STYLES:
            raise ValueError(f"facilitator_type must be one of {sorted(STYLES)}, "
                             f"got {self.facilitator_type!r}")


def seat_azimuths(num_people: int) -> np.ndarray:
    """Equally spaced seats, facilitator (seat 0) at azimuth 0; + = to the camera's right."""
    return np.arctan2(np.sin(2 * np.pi * np.arange(num_people) / num_people),
                      np.cos(2 * np.pi * np.arange(num_people) / num_people))


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Normalised minimum-jerk position profile on τ ∈ [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def _lognormal(rng, median, sigma, size):
    return median * np.exp(sigma * rng.standard_normal(size))


def _speaker_track(cfg: SimConfig, style: Style, rng) -> tuple[np.ndarray, np.ndarray]:
    """Turn starts (s) and speakers; the turn `i` lasts until `starts[i + 1]`."""
    total = cfg.num_frames / cfg.fps
    n = int(3 * total / min(cfg.turn_median_s, style.turn_median_s)) + 10
    fac = rng.random(n) < style.speak_share
    speakers = np.where(fac, 0, rng.integers(1, cfg.num_people, n))
    medians = np.where(fac, style.turn_median_s, cfg.turn_median_s)
    durations = _lognormal(rng, 1.0, cfg.turn_sigma, n) * medians
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    keep = starts < total
    return starts[keep], speakers[keep]


@dataclasses.dataclass(frozen=True)
class DwellEvents:
    """One person's candidate segment starts (s) before merging: `natural [N]` the ticks of the
    log-normal dwell clock (its origin is t = 0), and per turn `reorient_at [R]` the turn's start
    + a latency and `reorients [R]` whether this person re-orients after it."""

    natural: np.ndarray
    reorient_at: np.ndarray
    reorients: np.ndarray


def _dwell_events(cfg: SimConfig, dwell_median: float, turn_starts, rng) -> DwellEvents:
    total = cfg.num_frames / cfg.fps
    n = int(3 * total / dwell_median) + 10
    natural = np.cumsum(_lognormal(rng, dwell_median, cfg.dwell_sigma, n))
    lat = rng.uniform(*cfg.reorient_latency_s, len(turn_starts))
    return DwellEvents(natural, turn_starts + lat, rng.random(len(turn_starts)) < cfg.reorient_prob)


def merge_segments(cfg: SimConfig, events: DwellEvents) -> np.ndarray:
    """Dwell-segment start times (s): t = 0, the clock's ticks and the re-orientations but the
    first, those within `min_segment_s` of the candidate before them merged into it."""
    total = cfg.num_frames / cfg.fps
    reorient = events.reorient_at[events.reorients]
    starts = np.sort(np.concatenate([[0.0], events.natural, reorient[1:]]))
    starts = starts[starts < total]
    keep = np.concatenate([[True], np.diff(starts) >= cfg.min_segment_s])
    return starts[keep]


def _choose(rng, probs: np.ndarray) -> np.ndarray:
    """One categorical draw per row of `probs [N, K]`."""
    cdf = np.cumsum(probs, axis=1)
    u = rng.random(len(probs))[:, None] * cdf[:, -1:]
    return np.minimum((u > cdf).sum(axis=1), probs.shape[1] - 1)


def _targets(cfg, style, person, seg_starts, turn_starts, speakers, angles, rng):
    """`[S, 2]` gaze targets and `[S]` target ids (person index, or -1 = away)."""
    p = cfg.num_people
    spk = speakers[np.searchsorted(turn_starts, seg_starts, side="right") - 1]
    is_fac = person == 0
    # Candidate weights: columns 0..P-1 = persons, column P = away.
    w = np.zeros((len(seg_starts), p + 1))
    listening = spk != person
    speaking = ~listening
    rows = np.arange(len(seg_starts))
    look_spk = style.look_speaker_listening if is_fac else cfg.look_speaker_listening
    look_lis = style.look_listener_speaking if is_fac else cfg.look_listener_speaking
    # Listening: the speaker, another listener, or away.
    w[rows[listening], spk[listening]] = look_spk
    others = np.ones((len(seg_starts), p), bool)
    others[:, person] = False
    others[rows, spk] = False
    n_others = np.maximum(others.sum(1, keepdims=True), 1)
    other_w = np.where(others, cfg.look_other_listening / n_others, 0.0)
    w[listening, :p] += other_w[listening]
    w[listening, p] = np.clip(1 - look_spk - cfg.look_other_listening, 0, 1)
    # Speaking: one of the listeners (participants favour the facilitator x2), or away.
    lis = np.ones(p)
    lis[person] = 0
    if not is_fac:
        lis[0] = 2.0
    w[speaking, :p] = look_lis * lis / lis.sum()
    w[speaking, p] = 1 - look_lis
    ids = _choose(rng, w)
    ids = np.where(ids == p, -1, ids)
    person_t = angles[person][np.clip(ids, 0, None)]
    jitter = rng.standard_normal((len(ids), 2)) * np.asarray(cfg.target_jitter)
    if is_fac:
        away = np.stack([style.away_yaw + 0.1 * rng.standard_normal(len(ids)),
                         style.away_pitch + 0.05 * rng.standard_normal(len(ids))], -1)
    else:
        away = np.stack([cfg.away_yaw_std * rng.standard_normal(len(ids)),
                         cfg.away_pitch_mean + 0.1 * rng.standard_normal(len(ids))], -1)
    target = np.where(ids[:, None] >= 0, person_t + jitter, away)
    return target, ids


def render(seg_starts_s, targets, fps, num_frames, t0, k, start=None):
    """Vectorised minimum-jerk trajectory `[T, 2]` through `targets [S, 2]`.

    Segment `i` starts at `seg_starts_s[i]`; the shift from target i-1 to i takes
    `t0 + k * |Δ|` seconds, capped at the segment length. `start`: the gaze before the first
    shift (default: the first target, i.e. no initial shift).
    """
    t = np.arange(num_frames) / fps
    prev = np.concatenate([[targets[0] if start is None else start], targets[:-1]])
    amp = np.linalg.norm(targets - prev, axis=1)
    seg_len = np.diff(np.concatenate([seg_starts_s, [np.inf]]))
    dur = np.minimum(t0 + k * amp, seg_len)
    i = np.searchsorted(seg_starts_s, t, side="right") - 1
    tau = (t - seg_starts_s[i]) / dur[i]
    return prev[i] + (targets[i] - prev[i]) * min_jerk(tau)[:, None]


def _sway(rng, num_frames, fps, amplitude):
    t = np.arange(num_frames) / fps
    f = rng.uniform(0.05, 0.4, (3, 2))
    ph = rng.uniform(0, 2 * np.pi, (3, 2))
    return amplitude / np.sqrt(3) * np.sin(2 * np.pi * f[None] * t[:, None, None]
                                           + ph[None]).sum(1)


def _dropouts(cfg, rng) -> np.ndarray:
    """`[T]` bool, True = detected."""
    n = rng.poisson(cfg.dropout_rate_hz * cfg.num_frames / cfg.fps)
    starts = rng.integers(0, cfg.num_frames, n)
    long = rng.random(n) < cfg.dropout_long_fraction
    lengths = np.where(long, np.ceil(_lognormal(rng, cfg.dropout_long_median_frames, 0.5, n)),
                       rng.geometric(0.5, n)).astype(int)
    delta = np.zeros(cfg.num_frames + 1, int)
    np.add.at(delta, starts, 1)
    np.add.at(delta, np.minimum(starts + lengths, cfg.num_frames), -1)
    return np.cumsum(delta)[:-1] == 0


def _draw_people(cfg, style, rng, turn_starts, speakers, angles):
    """Per person in seat order, the draws of `simulate_session`: `(DwellEvents, segment starts
    [S] (s), targets [S, 2] (rad), target ids [S])`."""
    out = []
    for person in range(cfg.num_people):  # a loop over people (<= 6), not frames
        dwell = style.dwell_median_s if person == 0 else cfg.dwell_median_s
        events = _dwell_events(cfg, dwell, turn_starts, rng)
        segs = merge_segments(cfg, events)
        targets, ids = _targets(cfg, style, person, segs, turn_starts, speakers, angles, rng)
        out.append((events, segs, targets, ids))
    return out


@dataclasses.dataclass(frozen=True)
class FacilitatorDraws:
    """What `simulate_session` drew for the facilitator (seat 0) and the turns: `turn_starts [U]`
    (s) and `speakers [U]`; its `events` (`DwellEvents`), merged segment starts `segments [S]`
    (s), `targets [S, 2]` and `target_ids [S]` (-1 = away); its head sway `sway [T, 2]` (rad);
    `faces [P, 2]` the (yaw, pitch) at which it looks at each seat."""

    turn_starts: np.ndarray
    speakers: np.ndarray
    events: DwellEvents
    segments: np.ndarray
    targets: np.ndarray
    target_ids: np.ndarray
    sway: np.ndarray
    faces: np.ndarray


def replay_facilitator(cfg: SimConfig, seed: int) -> FacilitatorDraws:
    """The facilitator's hidden draws in the session `simulate_session(cfg, seed)` makes, drawn
    again in its order (`render(segments, targets, …)` is its `SessionTruth.clean[:, 0]`)."""
    rng = np.random.default_rng(seed)
    style = STYLES[cfg.facilitator_type]
    angles = look_at_angles(seat_azimuths(cfg.num_people), None, cfg.seat_radius_m)
    turn_starts, speakers = _speaker_track(cfg, style, rng)
    (events, segs, targets, ids), *_ = _draw_people(cfg, style, rng, turn_starts, speakers,
                                                     angles)
    sway = _sway(rng, cfg.num_frames, cfg.fps, cfg.sway_amplitude)  # seat 0's is drawn first
    return FacilitatorDraws(turn_starts, speakers, events, segs, targets, ids, sway, angles[0])


@dataclasses.dataclass
class SessionTruth:
    """What the simulator knows and a recording would not: `speaker [T]`, `target [T, P]`
    (looked-at person, -1 = away, per frame after the shift onset), noiseless `clean [T, P, 2]`."""

    speaker: np.ndarray
    target: np.ndarray
    clean: np.ndarray


# The angular width of a 16 cm face seen from the camera at the seats' 1.2 m: 2 atan(0.08 / 1.2).
FACE_WIDTH_RAD = 0.133


def simulate_session(cfg: SimConfig, seed: int, name: str = "session"):
    """Returns `(GazeTable, SessionTruth)` for one seeded session."""
    rng = np.random.default_rng(seed)
    style = STYLES[cfg.facilitator_type]
    az = seat_azimuths(cfg.num_people)
    angles = look_at_angles(az, None, cfg.seat_radius_m)
    turn_starts, speakers = _speaker_track(cfg, style, rng)
    t = np.arange(cfg.num_frames) / cfg.fps
    speaker = speakers[np.searchsorted(turn_starts, t, side="right") - 1]
    p = cfg.num_people
    clean = np.zeros((cfg.num_frames, p, 2))
    looked = np.zeros((cfg.num_frames, p), int)
    for person, (_, segs, targets, ids) in enumerate(
            _draw_people(cfg, style, rng, turn_starts, speakers, angles)):
        clean[:, person] = render(segs, targets, cfg.fps, cfg.num_frames,
                                  cfg.shift_t0_s, cfg.shift_k_s_per_rad)
        looked[:, person] = ids[np.searchsorted(segs, t, side="right") - 1]
    gaze = clean.copy()
    for person in range(p):
        gaze[:, person] += _sway(rng, cfg.num_frames, cfg.fps, cfg.sway_amplitude)
    gaze += cfg.noise_std * rng.standard_normal(gaze.shape)
    valid = np.stack([_dropouts(cfg, rng) for _ in range(p)], 1)
    confidence = np.where(valid, 0.6 + 0.4 * rng.beta(5, 1.5, valid.shape),
                          0.3 * rng.random(valid.shape))
    table = GazeTable(
        yaw=np.where(valid, gaze[..., 0], np.nan), pitch=np.where(valid, gaze[..., 1], np.nan),
        valid=valid, confidence=confidence, fps=cfg.fps, facilitator_person=0,
        facilitator_type=cfg.facilitator_type, seat_azimuths_rad=az,
        source=f"simulator(seed={seed})", name=name,
        speaking=speaker[:, None] == np.arange(p)[None],  # [T, P]: the turn's holder talks
        # Faces where the seats are, at the camera's height, always seen (a dropout is the
        # gaze estimator's, not the face detector's).
        face_box=np.broadcast_to(np.stack([az, np.zeros(p), np.full(p, FACE_WIDTH_RAD)], -1),
                                 (cfg.num_frames, p, 3)).copy(),
        face_score=np.ones((cfg.num_frames, p)),
    )
    return table.validate(name), SessionTruth(speaker=speaker, target=looked, clean=clean)


# The default corpus mirrors the paper: 7 six-person and 9 four-person sessions, three styles.
CORPUS = (
    [(f"s{i + 1:02d}_{ft}_6p", 6, ft) for i, ft in enumerate(
        ["teacher", "teacher", "teacher", "music_teacher", "music_teacher", "musician",
         "musician"])]
    + [(f"s{i + 8:02d}_{ft}_4p", 4, ft) for i, ft in enumerate(
        ["teacher", "music_teacher", "musician"] * 3)]
)


def default_corpus(num_frames: int = 30_000, seed: int = 0):
    """Yields `(name, GazeTable, SessionTruth)` for the 16 default sessions."""
    for i, (name, p, ft) in enumerate(CORPUS):
        cfg = SimConfig(num_people=p, num_frames=num_frames, facilitator_type=ft)
        table, truth = simulate_session(cfg, seed=1000 * seed + i, name=name)
        yield name, table, truth


def corpus_complete(out: str) -> bool:
    """Whether `out` holds every default table and its sidecar."""
    return all(os.path.exists(os.path.join(out, f"{n}.csv")) and
               os.path.exists(meta_path(os.path.join(out, f"{n}.csv"))) for n, _, _ in CORPUS)


# Bump when the simulator's model changes what a seed produces: corpora of another version are
# refused (`build_corpus`), not reused.
SIMULATOR_VERSION = 1
MANIFEST = "corpus.json"  # in the corpus directory: the settings that made it
LOCK = ".corpus.lock"
MAX_NUM_FRAMES = 1_000_000  # per session: 9.3 h at 30 fps, ~0.4 GB of arrays while simulating


def corpus_manifest(num_frames: int, seed: int = 0) -> dict:
    """The settings that make the default corpus: simulator version, frames per session, seed,
    the sessions (`CORPUS`) and a fingerprint of the model's parameters (`SimConfig` defaults,
    `STYLES`), so a changed model is told apart even without a version bump."""
    model = repr((dataclasses.asdict(SimConfig()), {k: dataclasses.asdict(v)
                                                     for k, v in sorted(STYLES.items())}))
    return {"simulator_version": SIMULATOR_VERSION, "num_frames": int(num_frames),
            "seed": int(seed), "corpus": [list(c) for c in CORPUS],
            "model": hashlib.sha1(model.encode()).hexdigest()[:12]}


def check_num_frames(num_frames) -> None:
    """`UserError` unless `num_frames` (frames per simulated session) is an integer in
    [EPISODE_LENGTH, MAX_NUM_FRAMES]."""
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or not (
            EPISODE_LENGTH <= num_frames <= MAX_NUM_FRAMES):
        raise UserError(f"num_frames (frames per simulated session) must be an integer in "
                        f"[{EPISODE_LENGTH}, {MAX_NUM_FRAMES}] (one episode .. 9.3 h at 30 fps), "
                        f"got {num_frames!r}")


def _read_manifest(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            manifest = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: unreadable corpus manifest ({e}); delete the corpus "
                        "directory to rebuild it") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{path}: not a corpus manifest (a JSON object); delete the corpus "
                        "directory to rebuild it")
    return manifest


def _table_settings(out: str) -> dict:
    """`{"num_frames": ..., "seed": ...}` of a corpus written before manifests existed, from its
    tables (data lines / people, cheaply counted) and sidecars (`source`: the session's seed)."""
    frames, seeds = set(), set()
    for i, (name, p, _) in enumerate(CORPUS):
        path = os.path.join(out, f"{name}.csv")
        with open(path, "rb") as f:
            lines = sum(block.count(b"\n") for block in iter(lambda: f.read(1 << 20), b""))
        frames.add((lines - 1) // p)
        with open(meta_path(path), encoding="utf-8") as f:
            source = str(json.load(f).get("source", ""))
        m = re.fullmatch(r"simulator\(seed=(\d+)\)", source)
        seeds.add((int(m.group(1)) - i) // 1000 if m else None)
    return {"num_frames": frames.pop() if len(frames) == 1 else sorted(frames),
            "seed": seeds.pop() if len(seeds) == 1 else sorted(seeds, key=str)}


def _mismatch(out: str, have: dict, want: dict, where: str) -> UserError:
    diff = [k for k in want if have.get(k) != want[k]]
    listed = ", ".join(f"{k} {have.get(k)!r} (asked: {want[k]!r})" if k != "corpus" else
                       "the sessions (CORPUS)" for k in diff)
    return UserError(f"{out}: the corpus there was built with other settings ({where}): "
                     f"{listed}; use another corpus_dir, or delete {out} to rebuild it")


def build_corpus(out: str, num_frames: int = 30_000, seed: int = 0, force: bool = False) -> bool:
    """Writes the default corpus' tables to `out` (one line printed per table) and its manifest
    (`corpus.json`: `corpus_manifest`); returns False (and writes nothing) if the corpus is
    complete and not `force`.

    A complete corpus made with other settings (frames per session, seed, sessions, simulator
    version or model) is refused (`UserError` naming the settings that differ), never reused;
    one without a manifest (older code) is checked by its tables' frame counts and seeds, and
    gets a manifest when they agree. The build holds `out/.corpus.lock` (`ibc_jax.io.lock`)
    and first removes temp files a killed build left."""
    check_num_frames(num_frames)
    check_writable(out, "corpus_dir")
    with lock(os.path.join(out, LOCK), f"the corpus build in {out}"):
        remove_litter(out, ("*.tmp-*",), "a killed corpus build")
        want = corpus_manifest(num_frames, seed)
        mpath = os.path.join(out, MANIFEST)
        have = _read_manifest(mpath) if os.path.exists(mpath) else None
        complete = corpus_complete(out)
        if not force:
            if have is not None and have != want:
                raise _mismatch(out, have, want, mpath)
            if complete:
                if have is None:
                    found = _table_settings(out)
                    if any(found[k] != want[k] for k in found):
                        raise _mismatch(out, found, {k: want[k] for k in found},
                                        "its tables; no corpus.json")
                    atomic_json(mpath, want)
                return False
        atomic_json(mpath, want)  # first: the tables being written belong to these settings
        for name, table, _ in default_corpus(num_frames, seed):
            write_table(table, os.path.join(out, f"{name}.csv"))
            print(f"  {name}: {table.num_frames} frames, {table.num_people} people, "
                  f"{100 * (1 - table.valid.mean()):.1f}% invalid", flush=True)
    return True
