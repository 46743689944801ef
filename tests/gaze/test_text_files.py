"""data_prep/gaze/text_files.py: one UTF-8 reader for every user file of the gaze layer."""

import pytest

from data_prep.gaze.recording_spec import RecordingsError, read_spec
from data_prep.gaze.text_files import decode_utf8, read_utf8
from ibc_jax.errors import UserError


class _Mine(UserError):
    pass


def test_decode_drops_the_byte_order_mark_and_keeps_the_text():
    text = "frame,pitch\n0,0.25\n"
    assert decode_utf8("x.csv", b"\xef\xbb\xbf" + text.encode()) == text
    assert decode_utf8("x.csv", "é,ü\n".encode()) == "é,ü\n"


# Offsets and lines counted by hand: the first byte that cannot start or continue a character.
@pytest.mark.parametrize("raw, line, offset", [
    (b"\xff", 1, 0),
    (b"a\nb\n\xe9t\xe9\n", 3, 4),
    (b"a\r\nb\r\n\r\nc\x80", 4, 9),
])
def test_decode_names_the_line_and_offset_of_the_first_bad_byte(raw, line, offset):
    with pytest.raises(_Mine, match=rf"^f\.txt: line {line}: not UTF-8 text .* at offset "
                                    rf"{offset}\)$"):
        decode_utf8("f.txt", raw, _Mine)


def test_read_names_the_missing_file_in_the_callers_error(tmp_path):
    gone = tmp_path / "gone.json"
    with pytest.raises(_Mine, match=r"gone\.json: cannot open the spec \("):
        read_utf8(str(gone), _Mine, what="the spec")
    with pytest.raises(UserError, match=r"gone\.json: cannot open \("):
        read_utf8(str(gone))
    (tmp_path / "ok.txt").write_bytes("\ufeffhé\n".encode())
    assert read_utf8(str(tmp_path / "ok.txt"), _Mine) == "hé\n"


def test_a_spec_that_is_not_utf8_names_its_line(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_bytes(b'{"sessions": [\n  {"name": "caf\xe9"}]}\n')
    with pytest.raises(RecordingsError, match=r"spec\.json: line 2: not UTF-8 text"):
        read_spec(str(spec))
