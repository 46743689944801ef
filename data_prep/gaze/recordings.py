"""A lab's own recordings → a corpus directory of gaze tables, checked, with a report.

Input: a JSON spec file naming, per session, the gaze files (per-person OpenFace CSVs, one
L2CS-style CSV, or a gaze table from `make video-gaze`), an RTTM file with its speaker → seat
map, the seats, the frame rate, the facilitator and its label; `data_prep.gaze.recording_spec`
reads and checks it (schema in docs/own_recordings.md).

`import_recordings(spec_path, out_dir)` reads and checks everything in memory, then writes the
tables (`<session>.csv` + `.meta.json`), `import_manifest.json` and `import_report.txt` into a
temporary directory beside `out_dir` and renames it into place: a failed import leaves nothing,
a repeated one (`overwrite=True`) replaces the corpus whole.

Checks, each a `RecordingsError` (a `UserError`: one line naming file, field and value):
  * the spec's fields (types, ranges, unknown keys, session names, labels `table.check_label`;
    `recording_spec.read_spec`);
  * the gaze files (the importers' own checks: columns, lines, values);
  * the RTTM file id against the session (a foreign RTTM is refused, naming the id it holds,
    the session it was given for and the `rttm.file_id` override); segments past the end are
    counted (a warning), none overlapping the session is refused (`rttm.speaking_from_rttm`);
  * the sign convention (`data_prep.gaze.signs`): refused when a flipped yaw or pitch puts the
    gaze on the speaker's face clearly more often than the documented signs, naming the spec's
    `sign_yaw` / `sign_pitch` fix (`accept_signs=True` imports anyway, with a warning);
  * duplicates: one file in two places, two files with the same bytes, two sessions sharing a
    stretch of identical gaze (`OVERLAP_FRAMES` frames), two sessions of one name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import warnings

import numpy as np

from data_prep.gaze import importers, rttm, signs
from data_prep.gaze.recording_spec import RecordingsError, SessionSpec, read_spec
from data_prep.gaze.splits import make_splits, single_session_folds, split_name
from data_prep.gaze.table import GazeTable, read_table, write_table
from data_prep.gaze.windows import make_episodes
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_write
from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS

MANIFEST = "import_manifest.json"
REPORT = "import_report.txt"
OVERLAP_FRAMES = 50      # two sessions sharing this many frames of identical gaze overlap
EPISODE_STRIDE = 10      # the report's episode counts: 50-frame episodes every 10 frames
def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_duplicate_files(sessions: list[SessionSpec]) -> dict:
    """Raises `RecordingsError` when one file serves twice (two persons, two sessions, gaze and
    RTTM) or two files hold the same bytes; returns {path: sha256}."""
    seen, by_hash = {}, {}
    for s in sessions:
        uses = [(f"{s.where}.gaze.files[{p}]" if p is not None else f"{s.where}.gaze.file", path)
                for p, path in s.gaze.files.items()]
        if s.rttm:
            uses.append((f"{s.where}.rttm.file", s.rttm.file))
        for what, path in uses:
            real = os.path.realpath(path)
            if real in seen:
                raise RecordingsError(f"{what}: {path} is also {seen[real][0]}: the same file "
                                      f"twice (a copy-paste slip in the spec?)")
            seen[real] = (what, path)
            digest = _sha256(path)
            if digest in by_hash:
                other_what, other = by_hash[digest]
                raise RecordingsError(f"{what}: {path} has the same content as {other} "
                                      f"({other_what}): the same recording twice?")
            by_hash[digest] = (what, path)
    return {path: digest for digest, (_, path) in by_hash.items()}


def check_overlaps(tables: list[GazeTable], frames: int = OVERLAP_FRAMES) -> None:
    """Raises `RecordingsError` when two sessions share `frames` consecutive frames of
    identical facilitator gaze (all valid, not constant): one recording imported twice, or
    two cuts of it that overlap. Every window of every table is hashed (16-byte digests)."""
    windows = {}
    for t in tables:
        f = t.facilitator_person
        if t.num_frames < frames:
            continue
        ok = t.valid[:, f]
        # Rounded to 1e-5 rad: the same numbers written with other formatting still match.
        g = np.round(np.stack([np.where(ok, t.yaw[:, f], 0.0), np.where(ok, t.pitch[:, f], 0.0)],
                              -1), 5)
        win = np.lib.stride_tricks.sliding_window_view(g, frames, axis=0)   # [W, 2, frames]
        full = np.lib.stride_tricks.sliding_window_view(ok, frames).all(-1)
        moving = np.ptp(win, axis=-1).max(-1) > 1e-4
        mine = {}
        for start in np.flatnonzero(full & moving):
            key = hashlib.blake2b(np.ascontiguousarray(win[start]).tobytes(),
                                  digest_size=16).digest()
            if key in windows:
                other, o_start = windows[key]
                raise RecordingsError(
                    f"sessions {other!r} and {t.name!r} overlap: frames {o_start}-"
                    f"{o_start + frames - 1} of {other!r} and {start}-{start + frames - 1} of "
                    f"{t.name!r} hold the same facilitator gaze (the same recording twice, or "
                    f"two overlapping cuts of it?)")
            mine.setdefault(key, (t.name, int(start)))
        windows.update(mine)


# -- one session -----------------------------------------------------------------------------------

@dataclasses.dataclass
class SessionResult:
    """A session's table, its sign check and what the report says about it (`warnings`)."""

    table: GazeTable
    spec: SessionSpec
    sign_check: signs.SignCheck
    rttm_segments: int = 0
    warnings: list = dataclasses.field(default_factory=list)


def _flip(table: GazeTable, sign_yaw: float, sign_pitch: float) -> GazeTable:
    if sign_yaw == 1 and sign_pitch == 1:
        return table
    return dataclasses.replace(table, yaw=sign_yaw * table.yaw, pitch=sign_pitch * table.pitch)


def _gaze_table(s: SessionSpec) -> GazeTable:
    g = s.gaze
    if g.format == "openface":
        return importers.import_openface(
            {path: person for person, path in g.files.items()}, np.asarray(s.seat_azimuths_rad),
            s.facilitator, s.label, fps=s.fps, num_frames=s.num_frames, use=g.use,
            min_confidence=g.min_confidence, sign_yaw=g.sign_yaw, sign_pitch=g.sign_pitch,
            face_id=g.face_id, name=s.name)
    path = g.files[None]
    if g.format == "l2cs":
        t = importers.import_l2cs(path, g.face_to_person, np.asarray(s.seat_azimuths_rad),
                                  s.facilitator, s.label, fps=s.fps, num_frames=s.num_frames,
                                  degrees=g.degrees, name=s.name)
        return _flip(t, g.sign_yaw, g.sign_pitch).validate(s.where)
    t = read_table(path)
    for field, spec_value, value in (
            ("fps", s.fps, t.fps), ("facilitator", s.facilitator, t.facilitator_person)):
        if spec_value is not None and spec_value != value:
            raise RecordingsError(f"{s.where}.{field} = {spec_value} but the table {path} has "
                                  f"{value}: drop the key (a table carries its own) or fix it")
    if s.seat_azimuths_rad is not None and not np.allclose(
            np.angle(np.exp(1j * (np.asarray(s.seat_azimuths_rad) - t.seat_azimuths_rad))), 0,
            atol=1e-4):
        raise RecordingsError(f"{s.where}: seat azimuths differ from those of the table {path} "
                              f"({np.degrees(t.seat_azimuths_rad).round(1).tolist()}°): drop "
                              f"the key or fix it")
    if s.num_frames is not None and s.num_frames != t.num_frames:
        raise RecordingsError(f"{s.where}.num_frames = {s.num_frames} but the table {path} has "
                              f"{t.num_frames} frames")
    t = dataclasses.replace(t, name=s.name, facilitator_type=s.label or t.facilitator_type,
                            source=f"table:{path}")
    return _flip(t, g.sign_yaw, g.sign_pitch).validate(s.where)


def _rttm_id(s: SessionSpec, all_sessions: list[SessionSpec]) -> None:
    """A foreign RTTM (its file id is not the session's) is refused, naming the fix."""
    r = s.rttm
    ids = sorted({seg.file_id for seg in rttm.read_rttm(r.file)})
    if r.file_id in ids:
        return
    owners = [o.name for o in all_sessions if o is not s and (
        o.rttm.file_id if o.rttm else o.name) in ids]
    whose = f" — that is session {owners[0]!r}'s id: RTTM files swapped?" if owners else ""
    if not ids:
        raise RecordingsError(f"{r.file}: no SPEAKER line (given for session {s.name!r}, "
                              f"{s.where}.rttm)")
    raise RecordingsError(
        f"{r.file}: holds file id(s) {ids}{whose}; it was given for session {s.name!r} "
        f"({s.where}.rttm), which expects file id {r.file_id!r}: give that session's RTTM, or, "
        f"if this file is its recording under another id, set \"file_id\": \"{ids[0]}\" in "
        f"{s.key}.rttm")


def import_session(s: SessionSpec, all_sessions: list[SessionSpec],
                   accept_signs: bool = False) -> SessionResult:
    """Reads one session's files into a checked `GazeTable` (module doc)."""
    table = _gaze_table(s)
    if len(table.participants) > MAX_PARTICIPANTS:
        raise RecordingsError(f"{s.where}: {table.num_people} people; the gaze task observes "
                              f"at most {MAX_PARTICIPANTS} participants besides the "
                              f"facilitator ({MAX_PARTICIPANTS + 1} people)")
    result_warnings = []
    segments = 0
    if s.rttm is not None:
        _rttm_id(s, all_sessions)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", rttm.RTTMWarning)
            speaking = rttm.speaking_from_rttm(
                s.rttm.file, s.rttm.speakers, table.num_frames, table.fps, table.num_people,
                file_id=s.rttm.file_id, ignore_speakers=s.rttm.ignore)
        result_warnings += [str(w.message) for w in caught
                            if issubclass(w.category, rttm.RTTMWarning)]
        segments = sum(1 for seg in rttm.read_rttm(s.rttm.file)
                       if seg.file_id == s.rttm.file_id and seg.speaker not in s.rttm.ignore)
        table = table.with_speaking(speaking)
    elevations = s.seat_elevations_rad
    if elevations is None:
        elevations = table.extra.get("seat_elevations_rad")
    check = signs.check_signs(table, elevations)
    if elevations is not None:
        table.extra["seat_elevations_rad"] = [float(e) for e in elevations]
    if check.flipped:
        fix = _sign_fix(s, check.flipped)
        message = f"session {s.name!r}: {check.describe()}; fix: {fix}"
        if not accept_signs:
            raise RecordingsError(message + ", or pass --accept_signs to import it as it is")
        result_warnings.append("IMPORTED DESPITE THE SIGN CHECK: " + message)
    for person, hyp in check.flipped_people():
        fr = check.per_person[person][1]
        result_warnings.append(f"person {person}'s own gaze favours {hyp} ({fr[hyp]:.2f} vs "
                               f"documented {fr['documented']:.2f}): is that file from another "
                               f"tool or setting?")
    if check.conclusive and check.axis("yaw") == "undecided":
        result_warnings.append("the sign check could not confirm yaw" + (
            " (no RTTM: with mirror-symmetric seats only speech tells a yaw flip)"
            if s.rttm is None else ""))
    if check.conclusive and check.axis("pitch") == "undecided":
        result_warnings.append("the sign check could not confirm pitch" + (
            " (no seat elevations: give seat_elevations_deg, the faces' elevation above the "
            "camera)" if not check.pitch_visible else ""))
    return SessionResult(table, s, check, segments, result_warnings)


def _sign_fix(s: SessionSpec, hypothesis: str) -> str:
    g = s.gaze
    keys = [k for k, axis in (("sign_yaw", "yaw"), ("sign_pitch", "pitch")) if axis in hypothesis]
    now = {"sign_yaw": g.sign_yaw, "sign_pitch": g.sign_pitch}
    return " and ".join(f"set \"{k}\": {int(-now[k])} in {s.key}.gaze (now {int(now[k])})"
                        for k in keys)


# -- the report ------------------------------------------------------------------------------------

def _runs(invalid: np.ndarray) -> np.ndarray:
    """Lengths (frames) of the runs of True in `invalid [T]`."""
    d = np.diff(np.concatenate([[0], invalid.astype(int), [0]]))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


def session_report(r: SessionResult) -> list[str]:
    """The report's lines for one session: length, people (coverage, speech, gaps), RTTM,
    sign check, episodes, warnings."""
    t, s = r.table, r.spec
    src = {"openface": f"OpenFace {s.gaze.use} ({len(s.gaze.files)} files)",
           "l2cs": "L2CS rows", "table": "gaze table"}[s.gaze.format]
    lines = [f"{t.name}: {t.num_frames} frames at {t.fps:g} fps ({t.num_frames / t.fps:.1f} s), "
             f"{t.num_people} people, label {t.facilitator_type!r}, facilitator person "
             f"{t.facilitator_person}; {src}" + (
                 f", RTTM {os.path.basename(s.rttm.file)} (file id {s.rttm.file_id!r}, "
                 f"{r.rttm_segments} segments)" if s.rttm else ", no RTTM (speech unknown)")]
    lines.append("  person  role         seat az  coverage  speech  gaps (count, longest)")
    for p in range(t.num_people):
        runs = _runs(~t.valid[:, p])
        speech = f"{t.speaking[:, p].mean():6.1%}" if t.speaking is not None else "     –"
        gaps = f"{len(runs)}, {runs.max() / t.fps:.2f} s" if len(runs) else "0"
        lines.append(f"  {p:<6d}  {'facilitator' if p == t.facilitator_person else 'participant':11s}"
                     f"  {np.degrees(t.seat_azimuths_rad[p]):6.1f}°  {t.valid[:, p].mean():7.1%}"
                     f"  {speech}  {gaps}")
    lines.append("  " + r.sign_check.describe())
    fac = r.sign_check.facilitator
    lines.append(f"  the facilitator alone: documented {fac['documented']:.2f}, yaw flipped "
                 f"{fac['yaw flipped']:.2f}, pitch flipped {fac['pitch flipped']:.2f}")
    counts = {rule: make_episodes(t, stride=EPISODE_STRIDE, require_participants=rule)[1]
              for rule in (True, False)}
    lines.append(f"  episodes (50 frames every {EPISODE_STRIDE}): {counts[False]['kept']} of "
                 f"{counts[False]['candidates']} under the lenient rule "
                 f"(--config.task.require_participants=False), {counts[True]['kept']} under "
                 f"the paper's")
    lines += [f"  warning: {w}" for w in r.warnings]
    return lines


def splits_report(tables: list[GazeTable], k: int) -> list[str]:
    """The kfold splits the corpus gives with `k` folds, and the single-session warnings."""
    sessions = [(t.name, t.num_people, t.facilitator_type) for t in tables]
    try:
        splits = make_splits(sessions, "kfold", k=k)
    except UserError as e:
        return [f"splits (kfold, k={k}): none: {e}"]
    lines = [f"splits (kfold, k={k}, by session within each label):"]
    for (ft, fold), (train, test) in sorted(splits.items()):
        lines.append(f"  {split_name(ft, fold, 'train')[:-6]}: train {train}, test {test}")
    lines += [f"  warning: {w}" for w in single_session_folds(splits)]
    return lines


def speech_report(tables: list[GazeTable]) -> list[str]:
    """A warning when some sessions have speech activity and others not (the shards refuse
    to mix them in a split), or none has it (the default design's speaking cue needs it)."""
    without = [t.name for t in tables if t.speaking is None]
    if not without:
        return []
    if len(without) < len(tables):
        return [f"warning: sessions {without} have no RTTM while the others do: a split "
                f"mixing them is refused when the shards are read; give every session an "
                f"RTTM, or none"]
    return ["warning: no session has speech activity (no RTTM): train with "
            "--config.task.designs=paper (the default design's speaking cue needs it)"]


# -- the corpus ------------------------------------------------------------------------------------

def _check_out(out_dir: str, overwrite: bool) -> None:
    if not os.path.exists(out_dir):
        return
    if not os.path.isdir(out_dir):
        raise RecordingsError(f"--out {out_dir}: exists and is not a directory")
    entries = os.listdir(out_dir)
    if not entries:
        return
    if not os.path.exists(os.path.join(out_dir, MANIFEST)):
        raise RecordingsError(f"--out {out_dir}: exists and holds files this import did not "
                              f"write (no {MANIFEST}); choose a new directory")
    if not overwrite:
        raise RecordingsError(f"--out {out_dir}: holds an imported corpus already; pass "
                              f"--overwrite to replace it as a whole")


def write_corpus(results: list[SessionResult], out_dir: str, manifest: dict, report: str,
                 overwrite: bool = False) -> None:
    """Writes the tables, manifest and report into a temporary directory beside `out_dir`,
    then renames it into place (the old corpus, if any, is removed only after that)."""
    _check_out(out_dir, overwrite)
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(os.path.abspath(out_dir))}.tmp-",
                           dir=parent)
    old = None
    try:
        for r in results:
            write_table(r.table, os.path.join(tmp, f"{r.table.name}.csv"))
        atomic_write(os.path.join(tmp, MANIFEST),
                     lambda f: json.dump(manifest, f, indent=2, allow_nan=False))
        atomic_write(os.path.join(tmp, REPORT), lambda f: f.write(report))
        if os.path.isdir(out_dir) and os.listdir(out_dir):
            old = f"{tmp}.old"
            os.rename(out_dir, old)
        os.replace(tmp, out_dir)
    except BaseException:
        if old and not os.path.exists(out_dir):
            os.rename(old, out_dir)                  # put the previous corpus back
            old = None
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if old:
            shutil.rmtree(old, ignore_errors=True)


def import_recordings(spec_path: str, out_dir: str, overwrite: bool = False,
                      accept_signs: bool = False, k: int = 2) -> dict:
    """The whole import (module doc): returns {"report": text, "results": [SessionResult],
    "manifest": dict}. Nothing is written unless every check passes."""
    _check_out(out_dir, overwrite)                   # before any work
    sessions = read_spec(spec_path)
    digests = check_duplicate_files(sessions)
    results = [import_session(s, sessions, accept_signs) for s in sessions]
    tables = [r.table for r in results]
    check_overlaps(tables)
    lines = []
    for r in results:
        lines += session_report(r) + [""]
    lines += splits_report(tables, k) + speech_report(tables)
    report = "\n".join(lines) + "\n"
    manifest = {
        "spec": os.path.abspath(spec_path),
        "sessions": [{
            "name": r.table.name, "label": r.table.facilitator_type,
            "frames": r.table.num_frames, "fps": r.table.fps,
            "sources": sorted([*r.spec.gaze.files.values()]
                              + ([r.spec.rttm.file] if r.spec.rttm else [])),
            "sign_check": {"statistic": r.sign_check.statistic,
                           "observations": r.sign_check.observations,
                           "fractions": r.sign_check.fractions,
                           "flipped": r.sign_check.flipped},
            "warnings": r.warnings,
        } for r in results],
        "sha256": {os.path.abspath(p): d for p, d in sorted(digests.items())},
    }
    write_corpus(results, out_dir, manifest, report, overwrite)
    return {"report": report, "results": results, "manifest": manifest}
