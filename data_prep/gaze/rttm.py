"""Speech activity from speaker-diarization RTTM files (NIST format), on a gaze table's frames.

* `read_rttm(path)`: the `SPEAKER` segments (`RTTMSegment`: file id, onset and duration in
  seconds, speaker name, line);
* `rttm_overlap(segments, duration_s)`: how they meet a session (`RTTMOverlap`);
* `speaking_from_rttm(path, speaker_to_seat, num_frames, fps, num_people)`: `[T, P]` bool
  speech per frame and seat;
* `add_rttm(table, path, speaker_to_seat)`: the table with its `speaking` column
  (data_prep/gaze/table.py).

A malformed file, a speaker the mapping does not know, or a file none of whose segments meets the
session raises `RTTMError` naming the file and line; segments past the session's end are cut
there with an `RTTMWarning` that counts them.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from data_prep.gaze.table import GazeTable
from data_prep.gaze.text_files import read_utf8
from ibc_jax.errors import UserError

RTTM_TYPES = ("SPEAKER", "SEGMENT", "NOSCORE", "NO_RT_METADATA", "LEXEME", "NON-LEX",
              "NON-SPEECH", "FILLER", "EDIT", "IP", "SU", "CB", "A/P", "SPKR-INFO")


class RTTMError(UserError):
    """A malformed RTTM file or a speaker the mapping does not know; names file and line."""


class RTTMWarning(UserWarning):
    """RTTM segments (partly) past the session's end: cut there, counted in the message."""


@dataclasses.dataclass(frozen=True)
class RTTMSegment:
    """One `SPEAKER` line: `onset_s`, `duration_s` (s), `speaker` (name), `line` (1-based)."""

    file_id: str
    onset_s: float
    duration_s: float
    speaker: str
    line: int


def read_rttm(path: str) -> list[RTTMSegment]:
    """The `SPEAKER` segments of an RTTM file (NIST format, one segment per line):

        SPEAKER <file> <channel> <onset> <duration> <NA> <NA> <speaker> <NA> [<NA>]

    Fields are separated by whitespace (9 or 10 fields; the last, the signal look-ahead
    time, is often omitted); onset and duration in seconds. Blank lines and `;;` comments are
    skipped, as are the other NIST record types (`SPKR-INFO`, `LEXEME`, ...). A line with
    another number of fields, an unknown record type, an onset or duration that is not a
    finite number, a negative onset or duration raises `RTTMError` naming file and line.
    """
    text = read_utf8(path, RTTMError).replace("\r\n", "\n")
    out = []
    for n, raw in enumerate(text.split("\n"), start=1):
        line = raw.strip()
        if not line or line.startswith(";;"):
            continue
        fields = line.split()
        where = f"{path}: line {n}"
        if fields[0] not in RTTM_TYPES:
            raise RTTMError(f"{where}: unknown record type {fields[0]!r} (an RTTM line starts "
                            f"with one of {', '.join(RTTM_TYPES)})")
        if fields[0] != "SPEAKER":
            continue
        if len(fields) not in (9, 10):
            raise RTTMError(f"{where}: a SPEAKER line has 9 or 10 fields (SPEAKER <file> "
                            f"<channel> <onset> <duration> <NA> <NA> <speaker> <NA> [<NA>]), "
                            f"got {len(fields)}: {line!r}")
        values = []
        for name, text_value in (("onset", fields[3]), ("duration", fields[4])):
            try:
                v = float(text_value)
            except ValueError:
                raise RTTMError(f"{where}: field {name!r} (field {4 if name == 'onset' else 5}): "
                                f"cannot parse {text_value!r} as a number of seconds") from None
            if not np.isfinite(v) or v < 0:
                raise RTTMError(f"{where}: field {name!r} must be a finite number >= 0 s, got "
                                f"{text_value!r}")
            values.append(v)
        out.append(RTTMSegment(fields[1], values[0], values[1], fields[7], n))
    return out


@dataclasses.dataclass(frozen=True)
class RTTMOverlap:
    """How an RTTM file's segments meet a session of `duration_s` seconds: `segments` counted,
    `inside` wholly within [0, duration_s), `partly_past` starting inside and ending past the
    end, `past` starting at or after the end; `first_onset_s`, `last_end_s` their span (s)."""

    segments: int
    inside: int
    partly_past: int
    past: int
    first_onset_s: float
    last_end_s: float
    duration_s: float

    @property
    def overlapping(self) -> int:
        return self.inside + self.partly_past

    def describe(self) -> str:
        return (f"{self.segments} segment(s) from {self.first_onset_s:.2f} to "
                f"{self.last_end_s:.2f} s on a {self.duration_s:.2f} s session: "
                f"{self.partly_past} end past it, {self.past} start past it")


def rttm_overlap(segments: list[RTTMSegment], duration_s: float) -> RTTMOverlap:
    """`RTTMOverlap` of `segments` with the session [0, `duration_s`) (s)."""
    onset = np.array([s.onset_s for s in segments], float)
    end = onset + np.array([s.duration_s for s in segments], float)
    past = onset >= duration_s
    partly = ~past & (end > duration_s)
    return RTTMOverlap(len(segments), int((~past & ~partly).sum()), int(partly.sum()),
                       int(past.sum()), float(onset.min()) if len(onset) else 0.0,
                       float(end.max()) if len(end) else 0.0, float(duration_s))


def speaking_from_rttm(path: str, speaker_to_seat: dict, num_frames: int, fps: float,
                       num_people: int, file_id: str | None = None,
                       ignore_speakers: tuple = ()) -> np.ndarray:
    """`[num_frames, num_people]` bool speech activity from an RTTM file.

    `speaker_to_seat` maps each RTTM speaker name to a person / seat index in
    `[0, num_people)` (several names may share a seat, e.g. a diarizer that split one voice in
    two). Frame `f` (at `f / fps` s) is speaking for a seat when some segment of a speaker
    mapped to it has `onset <= f / fps < onset + duration`. Overlaps: segments of one seat are
    joined (union); different seats talking at once are all marked (overlapped speech is kept,
    not resolved). A speaker missing from the mapping raises `RTTMError` naming file, line and
    speaker (list it in `ignore_speakers` to drop it, e.g. a moderator's microphone). A file
    holding several recordings (file ids) needs `file_id`. Segments past the session's end
    (`num_frames / fps` s) are cut there with an `RTTMWarning` counting them; a file none of
    whose (mapped) segments overlaps the session — another recording's, or one with a time
    offset — or that has no segment at all raises `RTTMError` (the speech cue would be all
    zeros, silently).
    """
    if not (isinstance(num_frames, (int, np.integer)) and num_frames >= 1):
        raise UserError(f"num_frames must be an integer >= 1, got {num_frames!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise UserError(f"fps must be a positive frame rate, got {fps!r}")
    for name, seat in speaker_to_seat.items():
        if not (isinstance(seat, (int, np.integer)) and 0 <= seat < num_people):
            raise UserError(f"{path}: speaker_to_seat[{name!r}] = {seat!r} is not a seat index "
                            f"in [0, {num_people})")
    segments = read_rttm(path)
    ids = sorted({s.file_id for s in segments})
    if file_id is None and len(ids) > 1:
        raise RTTMError(f"{path}: holds {len(ids)} recordings (file ids {ids}); pass file_id= "
                        f"to pick one")
    if file_id is not None:
        if file_id not in ids:
            raise RTTMError(f"{path}: no SPEAKER line for file id {file_id!r}; file ids: {ids}")
        segments = [s for s in segments if s.file_id == file_id]
    for s in segments:
        if s.speaker not in speaker_to_seat and s.speaker not in ignore_speakers:
            raise RTTMError(f"{path}: line {s.line}: speaker {s.speaker!r} is not in "
                            f"speaker_to_seat (known: {sorted(speaker_to_seat)}); map it to a "
                            f"seat or list it in ignore_speakers")
    which = f" for file id {file_id!r}" if file_id is not None else ""
    mapped = [s for s in segments if s.speaker not in ignore_speakers]
    if not mapped:
        raise RTTMError(f"{path}: no SPEAKER segment{which}" + (
            f" of a speaker not in ignore_speakers {sorted(ignore_speakers)}"
            if segments else "") + "; the speech cue would be all zeros")
    overlap = rttm_overlap(mapped, num_frames / fps)
    if overlap.overlapping == 0:
        raise RTTMError(f"{path}: none of its segments{which} overlaps the session "
                        f"({overlap.describe()}); is it another recording's RTTM, or are its "
                        f"times offset?")
    if overlap.partly_past or overlap.past:
        warnings.warn(RTTMWarning(f"{path}: {overlap.partly_past + overlap.past} of "
                                  f"{overlap.segments} segments run past the session's end "
                                  f"and are cut there ({overlap.describe()})"), stacklevel=2)
    delta = np.zeros((num_frames + 1, num_people), np.int64)
    for s in mapped:
        # Frames f with onset <= f / fps < onset + duration (1e-9 s slack for rounding).
        first = int(np.ceil(s.onset_s * fps - 1e-6))
        end = int(np.ceil((s.onset_s + s.duration_s) * fps - 1e-6))
        first, end = min(first, num_frames), min(end, num_frames)
        if end > first:
            seat = int(speaker_to_seat[s.speaker])
            delta[first, seat] += 1
            delta[end, seat] -= 1
    return np.cumsum(delta, axis=0)[:-1] > 0


def add_rttm(table: GazeTable, path: str, speaker_to_seat: dict, file_id: str | None = None,
             ignore_speakers: tuple = ()) -> GazeTable:
    """`table` with its `speaking` column from the RTTM file `path` (see `speaking_from_rttm`;
    the table's frame count and frame rate set the frame grid)."""
    speaking = speaking_from_rttm(path, speaker_to_seat, table.num_frames, table.fps,
                                  table.num_people, file_id, ignore_speakers)
    return table.with_speaking(speaking)
