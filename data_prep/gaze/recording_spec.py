"""The spec of a lab's recordings (`make import-recordings SPEC=spec.json`): the JSON file that
names, per session, the gaze files, the RTTM and its speaker → seat map, the seats, the frame
rate, the facilitator and its label (schema in docs/own_recordings.md), read into
`SessionSpec`s with every field checked.

Relative paths are relative to the spec file. `"defaults"` holds keys every session shares (a
session's own keys win; the `gaze` and `rttm` objects are merged key by key). Angles are given
in degrees (`*_deg`) or radians (`*_rad`) and held in radians. A bad field is a
`RecordingsError` (a `UserError`) naming the spec file, the field's path and the value.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from data_prep.gaze.simulator import CORPUS
from data_prep.gaze.table import label_problem
from data_prep.gaze.text_files import read_utf8
from ibc_jax.errors import UserError

FORMATS = ("openface", "l2cs", "table")
SESSION_KEYS = ("name", "fps", "label", "facilitator", "seat_azimuths_deg", "seat_azimuths_rad",
                "seat_elevations_deg", "seat_elevations_rad", "num_frames", "gaze", "rttm")
GAZE_KEYS = {"openface": ("format", "files", "use", "min_confidence", "sign_yaw", "sign_pitch",
                          "face_id"),
             "l2cs": ("format", "file", "face_to_person", "degrees", "sign_yaw", "sign_pitch"),
             "table": ("format", "file", "sign_yaw", "sign_pitch")}
RTTM_KEYS = ("file", "speakers", "file_id", "ignore")
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")
DEFAULT_NAMES = frozenset(name for name, _, _ in CORPUS)


class RecordingsError(UserError):
    """A bad spec or a failed check of a lab's recordings; the message names file and field."""


@dataclasses.dataclass(frozen=True)
class GazeSource:
    """Where a session's gaze comes from. `files`: {person: path} (openface) or one `file`
    (l2cs, table); `sign_yaw`, `sign_pitch` multiply the angles (openface: its axes → the
    table's, default -1; l2cs / table: as written, default +1)."""

    format: str
    files: dict
    use: str = "gaze"
    min_confidence: float = 0.5
    sign_yaw: float = 1.0
    sign_pitch: float = 1.0
    face_id: object = None
    face_to_person: dict | None = None
    degrees: bool = False


@dataclasses.dataclass(frozen=True)
class RTTMSource:
    """A session's RTTM: `file`, `speakers` {speaker name: seat}, the `file_id` its SPEAKER
    lines must carry (default: the session's name), speakers to `ignore`."""

    file: str
    speakers: dict
    file_id: str
    ignore: tuple = ()


@dataclasses.dataclass(frozen=True)
class SessionSpec:
    """One session of the spec; `where` names it in messages (`spec.json: sessions[1]`).
    Angles in radians; `seat_azimuths_rad` / `fps` / `facilitator` None for a table source
    (taken from its sidecar) unless the spec gives them."""

    name: str
    label: str | None
    fps: float | None
    facilitator: int | None
    seat_azimuths_rad: tuple | None
    seat_elevations_rad: tuple | None
    num_frames: int | None
    gaze: GazeSource
    rttm: RTTMSource | None
    where: str      # "<spec file>: sessions[i]", for messages
    key: str        # "sessions[i]", the spec's path to the session


class _Fields:
    """Typed access to one JSON object of the spec; errors name the spec file and the path."""

    def __init__(self, spec: str, obj, where: str, allowed):
        if not isinstance(obj, dict):
            raise RecordingsError(f"{spec}: {where} must be a JSON object, got "
                                  f"{type(obj).__name__}: {obj!r}")
        unknown = sorted(set(obj) - set(allowed))
        if unknown:
            raise RecordingsError(f"{spec}: {where}: unknown key(s) {unknown} (known: "
                                  f"{', '.join(allowed)})")
        self.spec, self.obj, self.where = spec, obj, where

    def fail(self, key: str, want: str):
        raise RecordingsError(f"{self.spec}: {self.where}.{key} must be {want}, got "
                              f"{self.obj[key]!r}")

    def get(self, key, kind, default=dataclasses.MISSING, want: str | None = None):
        if key not in self.obj:
            if default is dataclasses.MISSING:
                raise RecordingsError(f"{self.spec}: {self.where}: missing key {key!r}")
            return default
        v = self.obj[key]
        ok = {"str": lambda: isinstance(v, str) and v != "",
              "bool": lambda: isinstance(v, bool),
              "int": lambda: isinstance(v, int) and not isinstance(v, bool),
              "number": lambda: (isinstance(v, (int, float)) and not isinstance(v, bool)
                                 and np.isfinite(v)),
              "list": lambda: isinstance(v, list),
              "dict": lambda: isinstance(v, dict)}[kind]
        if not ok():
            self.fail(key, want or {"str": "a non-empty string", "bool": "true or false",
                                    "int": "an integer", "number": "a finite number",
                                    "list": "a list", "dict": "a JSON object"}[kind])
        return v

    def path(self, key, base: str) -> str:
        p = self.get(key, "str", want="a file path")
        full = p if os.path.isabs(p) else os.path.join(base, p)
        if not os.path.isfile(full):
            raise RecordingsError(f"{self.spec}: {self.where}.{key}: file {p!r} not found "
                                  f"({'not a file' if os.path.exists(full) else 'no such file'}"
                                  f"; relative paths are relative to the spec's directory)")
        return os.path.normpath(full)


def _merge(defaults: dict, session: dict) -> dict:
    out = {**defaults, **session}
    for key in ("gaze", "rttm"):
        if isinstance(defaults.get(key), dict) and isinstance(session.get(key), dict):
            out[key] = {**defaults[key], **session[key]}
    return out


def _angles(f: _Fields, name: str, count: int | None) -> tuple | None:
    """`<name>_deg` or `<name>_rad` (not both) as radians; `count` numbers when given."""
    keys = [k for k in (f"{name}_deg", f"{name}_rad") if k in f.obj]
    if not keys:
        return None
    if len(keys) == 2:
        raise RecordingsError(f"{f.spec}: {f.where}: give {name}_deg or {name}_rad, not both")
    key = keys[0]
    v = f.get(key, "list")
    if not all(isinstance(a, (int, float)) and not isinstance(a, bool) and np.isfinite(a)
               for a in v) or (count is not None and len(v) != count):
        f.fail(key, "a list of finite numbers" if count is None
               else f"a list of {count} finite numbers (one per seat)")
    a = np.asarray(v, float)
    return tuple(np.radians(a) if key.endswith("_deg") else a)


def _persons(f: _Fields, key: str, base: str) -> dict:
    """`files`: a list (index = person) or {"<person>": path}; returns {person: path}."""
    v = f.get(key, "list" if isinstance(f.obj.get(key), list) else "dict",
              want="a list of paths (one per person) or an object {person: path}")
    items = enumerate(v) if isinstance(v, list) else v.items()
    out = {}
    for person, p in items:
        try:
            person = int(person)
        except (TypeError, ValueError):
            raise RecordingsError(f"{f.spec}: {f.where}.{key}: key {person!r} is not a person "
                                  f"index") from None
        sub = _Fields(f.spec, {"file": p}, f"{f.where}.{key}[{person}]", ("file",))
        if p is None:
            continue                                 # a seat without a file: all invalid
        out[person] = sub.path("file", base)
    if not out:
        raise RecordingsError(f"{f.spec}: {f.where}.{key}: no gaze file")
    return out


def _gaze_source(spec: str, obj, where: str, base: str) -> GazeSource:
    if not isinstance(obj, dict) or "format" not in obj:
        raise RecordingsError(f"{spec}: {where} must be an object with a 'format' "
                              f"({', '.join(FORMATS)}), got {obj!r}")
    fmt = obj["format"]
    if fmt not in FORMATS:
        raise RecordingsError(f"{spec}: {where}.format must be one of {FORMATS}, got {fmt!r}")
    f = _Fields(spec, obj, where, GAZE_KEYS[fmt])
    sign_default = -1.0 if fmt == "openface" else 1.0
    signs_ = {}
    for key in ("sign_yaw", "sign_pitch"):
        s = f.get(key, "number", sign_default)
        if s not in (1, -1):
            f.fail(key, "1 or -1")
        signs_[key] = float(s)
    if fmt == "openface":
        use = f.get("use", "str", "gaze")
        if use not in ("gaze", "head"):
            f.fail("use", "'gaze' (gaze_angle_x/y or the eye vectors) or 'head' (pose_Rx/Ry)")
        conf = f.get("min_confidence", "number", 0.5)
        if not 0 <= conf <= 1:
            f.fail("min_confidence", "a number in [0, 1]")
        face_id = f.get("face_id", "int", None)
        return GazeSource("openface", _persons(f, "files", base), use=use, min_confidence=conf,
                          face_id=face_id, **signs_)
    if fmt == "l2cs":
        raw = f.get("face_to_person", "dict", want="an object {face id: person}")
        try:
            f2p = {int(k): int(v) for k, v in raw.items()}
        except (TypeError, ValueError):
            f.fail("face_to_person", "an object of integer face ids to person indices")
        return GazeSource("l2cs", {None: f.path("file", base)}, face_to_person=f2p,
                          degrees=f.get("degrees", "bool", False), **signs_)
    return GazeSource("table", {None: f.path("file", base)}, **signs_)


def _rttm_source(spec: str, obj, where: str, base: str, session: str,
                 num_people: int | None) -> RTTMSource:
    f = _Fields(spec, obj, where, RTTM_KEYS)
    path = f.path("file", base)
    speakers = f.get("speakers", "dict", want="an object {speaker name: seat}")
    for name, seat in speakers.items():
        if not (isinstance(seat, int) and not isinstance(seat, bool) and seat >= 0
                and (num_people is None or seat < num_people)):
            raise RecordingsError(f"{spec}: {where}.speakers[{name!r}] = {seat!r} is not a seat "
                                  f"index" + (f" in [0, {num_people})" if num_people else ""))
    ignore = f.get("ignore", "list", [])
    if not all(isinstance(s, str) for s in ignore):
        f.fail("ignore", "a list of speaker names")
    return RTTMSource(path, dict(speakers), f.get("file_id", "str", session), tuple(ignore))


def read_spec(path: str) -> list[SessionSpec]:
    """The sessions of the spec file `path` (module doc; docs/own_recordings.md), checked."""
    text = read_utf8(path, RecordingsError, what="the spec")
    try:
        top = json.loads(text)
    except json.JSONDecodeError as e:
        raise RecordingsError(f"{path}: line {e.lineno}, column {e.colno}: invalid JSON "
                              f"({e.msg})") from None
    base = os.path.dirname(path)   # relative paths in the spec: relative to its directory
    f = _Fields(path, top, "the spec", ("defaults", "sessions"))
    defaults = f.get("defaults", "dict", {})
    _Fields(path, defaults, "defaults", SESSION_KEYS[1:])   # unknown keys named early
    items = f.get("sessions", "list")
    if not items:
        raise RecordingsError(f"{path}: 'sessions' is empty: nothing to import")
    out, names = [], {}
    for i, item in enumerate(items):
        where = f"sessions[{i}]"
        if not isinstance(item, dict):
            raise RecordingsError(f"{path}: {where} must be a JSON object, got {item!r}")
        s = _Fields(path, _merge(defaults, item), where, SESSION_KEYS)
        name = s.get("name", "str")
        if not (set(name) <= NAME_CHARS and len(name) <= 64 and name[0].isalnum()):
            s.fail("name", "letters, digits, '_' and '-' (at most 64, starting with a letter "
                           "or digit): it names the table's file")
        if name in DEFAULT_NAMES:
            s.fail("name", "a name other than the simulated default corpus' (experiments/"
                           "gaze/run.py would add the simulated sessions beside it)")
        if name in names:
            raise RecordingsError(f"{path}: {where}.name {name!r} is also {names[name]}'s: "
                                  f"session names must differ")
        names[name] = where
        gaze = _gaze_source(path, s.get("gaze", "dict"), f"{where}.gaze", base)
        fps = s.get("fps", "number", None)
        if fps is not None and fps <= 0:
            s.fail("fps", "a positive frame rate (frames per second)")
        if fps is None and gaze.format != "table":
            raise RecordingsError(f"{path}: {where}: missing key 'fps' (frames per second of "
                                  f"the gaze files)")
        label = s.get("label", "str", None)
        if label is None and gaze.format != "table":
            raise RecordingsError(f"{path}: {where}: missing key 'label' (the facilitator's "
                                  f"label, e.g. \"moderator\")")
        if label is not None and label_problem(label):
            raise RecordingsError(f"{path}: {where}: label {label_problem(label)}")
        azimuths = _angles(s, "seat_azimuths", None)
        if azimuths is None and gaze.format != "table":
            raise RecordingsError(f"{path}: {where}: missing key 'seat_azimuths_deg' (or "
                                  f"'_rad'): each seat's azimuth around the camera")
        p = None if azimuths is None else len(azimuths)
        if p is not None and p < 2:
            s.fail("seat_azimuths_deg" if "seat_azimuths_deg" in s.obj else "seat_azimuths_rad",
                   "at least 2 seats")
        elevations = _angles(s, "seat_elevations", p)
        facilitator = s.get("facilitator", "int", None)
        if facilitator is None and gaze.format != "table":
            raise RecordingsError(f"{path}: {where}: missing key 'facilitator' (the "
                                  f"facilitator's person / seat index)")
        if facilitator is not None and p is not None and not 0 <= facilitator < p:
            s.fail("facilitator", f"a person index in [0, {p})")
        for person in gaze.files:
            if person is not None and not 0 <= person < p:
                raise RecordingsError(f"{path}: {where}.gaze.files: person {person} outside "
                                      f"[0, {p}) (seats: {p})")
        if gaze.face_to_person:
            bad = [v for v in gaze.face_to_person.values() if not 0 <= v < p]
            if bad:
                raise RecordingsError(f"{path}: {where}.gaze.face_to_person: person {bad[0]} "
                                      f"outside [0, {p})")
        num_frames = s.get("num_frames", "int", None)
        if num_frames is not None and num_frames < 1:
            s.fail("num_frames", "a positive frame count")
        rttm = s.obj.get("rttm")
        rttm = None if rttm is None else _rttm_source(path, rttm, f"{where}.rttm", base, name, p)
        out.append(SessionSpec(name, label, fps, facilitator, azimuths, elevations, num_frames,
                               gaze, rttm, f"{path}: {where}", where))
    return out


# -- duplicates ------------------------------------------------------------------------------------
