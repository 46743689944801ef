"""The optional `speaking` column of the gaze table, the simulator's speech track and the RTTM
(speaker diarization) importer."""

import dataclasses

import numpy as np
import pytest

from data_prep.gaze.rttm import (
    RTTMError,
    RTTMWarning,
    add_rttm,
    read_rttm,
    speaking_from_rttm,
)
from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.table import (
    COLUMNS,
    SPEAKING_COLUMN,
    GazeTableError,
    read_table,
    write_table,
)
from ibc_jax.errors import UserError
from tests.gaze.conftest import small_table


def test_speaking_round_trips_and_absent_is_unknown(tmp_path):
    table = small_table(t=6, p=4)
    path = str(tmp_path / "plain.csv")
    write_table(table, path)
    assert read_table(path).speaking is None  # no column: unknown, not "nobody talks"
    speaking = np.zeros((6, 4), bool)
    speaking[1:4, 2] = True
    speaking[3:6, 0] = True  # overlap at frame 3
    path = str(tmp_path / "s.csv")
    write_table(table.with_speaking(speaking), path)
    with open(path) as f:
        assert tuple(f.readline().strip().split(",")) == COLUMNS + (SPEAKING_COLUMN,)
        assert f.readline().strip().endswith(",0")
    back = read_table(path)
    assert back.speaking.dtype == bool
    np.testing.assert_array_equal(back.speaking, speaking)
    np.testing.assert_allclose(back.yaw, table.yaw, atol=1e-6)


def test_speaking_validated(tmp_path):
    table = small_table(t=3, p=2)
    with pytest.raises(GazeTableError, match="speaking has shape"):
        table.with_speaking(np.zeros((3, 3)))
    with pytest.raises(GazeTableError, match=r"speaking = 2.* \(frame 1, person 0\)"):
        table.with_speaking(np.array([[0, 1], [2, 0], [0, 0]]))
    path = tmp_path / "s.csv"
    write_table(table.with_speaking(np.zeros((3, 2))), str(path))
    lines = path.read_text().splitlines()
    lines[3] = lines[3][:-1] + "0.5"   # line 4 = frame 1, person 0
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 4, column 'speaking'"):
        read_table(str(path))
    lines[3] = lines[3][:-3] + "7"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"line 4, column 'speaking': must be 0 or 1, got '7'"):
        read_table(str(path))


def test_simulator_writes_its_turns():
    table, truth = simulate_session(SimConfig(num_people=4, num_frames=600), seed=3)
    assert table.speaking.shape == (600, 4)
    assert (table.speaking.sum(1) == 1).all()  # one turn holder per frame
    np.testing.assert_array_equal(table.speaking.argmax(1), truth.speaker)


GOOD = """;; a comment
SPEAKER sess1 1 0.00 0.50 <NA> <NA> alice <NA> <NA>
SPEAKER sess1 1 0.40 0.30 <NA> <NA> bob <NA> <NA>

SPKR-INFO sess1 1 <NA> <NA> <NA> adult_female alice <NA> <NA>
SPEAKER sess1 1 1.00 0.20 <NA> <NA> alice <NA>
SPEAKER sess1 1 1.10 0.30 <NA> <NA> alice <NA> <NA>
"""


def _independent(segments, seats, fps, t, p):
    """Frame by frame, in pure Python: f speaks if onset <= f / fps < onset + duration."""
    out = [[False] * p for _ in range(t)]
    for f in range(t):
        for onset, dur, who in segments:
            if onset <= f / fps + 1e-9 and f / fps < onset + dur - 1e-9:
                out[f][seats[who]] = True
    return np.array(out)


def test_rttm_good_file_and_overlaps(tmp_path):
    path = tmp_path / "d.rttm"
    path.write_text(GOOD)
    segs = read_rttm(str(path))
    assert [(s.speaker, s.line) for s in segs] == [("alice", 2), ("bob", 3), ("alice", 6),
                                                   ("alice", 7)]
    fps, t = 10.0, 16
    got = speaking_from_rttm(str(path), {"alice": 0, "bob": 2}, t, fps, 3)
    want = _independent([(0.0, 0.5, "alice"), (0.4, 0.3, "bob"), (1.0, 0.2, "alice"),
                         (1.1, 0.3, "alice")], {"alice": 0, "bob": 2}, fps, t, 3)
    np.testing.assert_array_equal(got, want)
    assert got[4].tolist() == [True, False, True]      # 0.4 s: both talk (overlap kept)
    assert got[:, 0].tolist() == [True] * 5 + [False] * 5 + [True] * 4 + [False] * 2  # union
    assert not got[:, 1].any()
    table = add_rttm(dataclasses.replace(small_table(t=t, p=3), fps=fps), str(path),
                     {"alice": 0, "bob": 2})
    np.testing.assert_array_equal(table.speaking, got)


@pytest.mark.parametrize("line, message", [
    ("SPEAKER s 1 0.0 0.5 <NA> <NA> alice", r"line 2: a SPEAKER line has 9 or 10 fields"),
    ("SPEAKER s 1 zero 0.5 <NA> <NA> alice <NA> <NA>",
     r"line 2: field 'onset' \(field 4\): cannot parse 'zero'"),
    ("SPEAKER s 1 0.0 -1 <NA> <NA> alice <NA> <NA>", r"line 2: field 'duration' must be a finite"),
    ("SPEAKER s 1 nan 1 <NA> <NA> alice <NA> <NA>", r"line 2: field 'onset' must be a finite"),
    ("SPEAKR s 1 0.0 1 <NA> <NA> alice <NA> <NA>", r"line 2: unknown record type 'SPEAKR'"),
])
def test_rttm_malformed_lines_name_file_and_line(tmp_path, line, message):
    path = tmp_path / "bad.rttm"
    path.write_text("SPEAKER s 1 0.0 0.5 <NA> <NA> alice <NA> <NA>\n" + line + "\n")
    with pytest.raises(RTTMError, match=r"bad\.rttm: " + message):
        speaking_from_rttm(str(path), {"alice": 0}, 10, 10.0, 2)
    assert issubclass(RTTMError, UserError)


def test_rttm_unreadable_files_raise_rttm_error(tmp_path):
    # Not UTF-8 (a Latin-1 speaker name on line 2) and missing: the RTTM's own error class,
    # naming the file and the line.
    path = tmp_path / "latin.rttm"
    path.write_bytes(b"SPEAKER s 1 0.0 0.5 <NA> <NA> alice <NA> <NA>\n"
                     b"SPEAKER s 1 0.5 0.5 <NA> <NA> j\xe9r\xf4me <NA> <NA>\n")
    with pytest.raises(RTTMError, match=r"latin\.rttm: line 2: not UTF-8 text \(byte b'\\xe9'"):
        read_rttm(str(path))
    with pytest.raises(RTTMError, match=r"gone\.rttm: cannot open"):
        speaking_from_rttm(str(tmp_path / "gone.rttm"), {"alice": 0}, 10, 10.0, 2)


def test_rttm_unknown_speaker_and_file_ids(tmp_path):
    path = tmp_path / "d.rttm"
    path.write_text(GOOD)
    with pytest.raises(RTTMError, match=r"d\.rttm: line 3: speaker 'bob' is not in "
                                        r"speaker_to_seat \(known: \['alice'\]\)"):
        speaking_from_rttm(str(path), {"alice": 0}, 16, 10.0, 3)
    got = speaking_from_rttm(str(path), {"alice": 0}, 16, 10.0, 3, ignore_speakers=("bob",))
    assert not got[:, 1:].any() and got[:, 0].sum() == 9
    with pytest.raises(UserError, match=r"speaker_to_seat\['bob'\] = 5 is not a seat"):
        speaking_from_rttm(str(path), {"alice": 0, "bob": 5}, 16, 10.0, 3)
    two = tmp_path / "two.rttm"
    two.write_text(GOOD + "SPEAKER other 1 0.0 9.0 <NA> <NA> bob <NA> <NA>\n")
    with pytest.raises(RTTMError, match=r"2 recordings \(file ids \['other', 'sess1'\]\)"):
        speaking_from_rttm(str(two), {"alice": 0, "bob": 1}, 16, 10.0, 3)
    with pytest.warns(RTTMWarning, match=r"1 of 1 segments run past the session's end"):
        only = speaking_from_rttm(str(two), {"alice": 0, "bob": 1}, 16, 10.0, 3, file_id="other")
    assert only[:, 1].all() and not only[:, 0].any()   # cut at the session's end
