"""The video pipeline's chunk-level pieces that a distributed run relies on (no Beam needed):
frames counted as the loop sees them, a chunk reached by seeking equal to the one reached by
decoding, and the finished-table record."""
import json

import cv2
import numpy as np
import pytest

from data_prep.video import decode, pipeline
from tests.data_prep import synth


def _frames(path):
    cap, out = cv2.VideoCapture(str(path)), []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


@pytest.mark.parametrize("fourcc, ext", [("MJPG", "avi"), ("mp4v", "mp4")])
def test_a_chunk_reached_by_seeking_is_the_chunk_read_in_order(tmp_path, fourcc, ext):
    """Frame k after `open_at(path, k)` (seek, or decoding the frames before it) is frame k of
    a read from the start, bit for bit, for an intra-only (MJPG) and an inter-coded (MPEG-4
    part 2, key frames 12 apart) stream."""
    path = tmp_path / f"v.{ext}"
    synth.write_video(path, [synth.background(128, 64, seed=i) for i in range(30)], fps=10.0,
                      fourcc=fourcc)
    ref = _frames(path)
    assert len(ref) == 30
    assert decode.count_frames(str(path), 1 << 62) == (30, True)
    assert decode.count_frames(str(path), 12) == (12, False)
    for start in (0, 7, 13, 29):
        for seek in (True, False):
            cap = decode.open_at(str(path), start, seek)
            ok, frame = cap.read()
            cap.release()
            assert ok and np.array_equal(frame, ref[start]), (start, seek)
    with pytest.raises(decode.VideoError, match=r"only 30 frames decode.*frame 31"):
        decode.open_at(str(path), 31, seek=False)


def test_table_done_records_the_merged_table(tmp_path):
    """`finish` records the table's digests; editing the table, its sidecar, or asking for
    another --max_frames makes it unfinished again."""
    seats = tmp_path / "seats.json"
    seats.write_text(json.dumps({"azimuths_deg": [0, 180], "facilitator_type": "teacher"}))
    video = tmp_path / "v.avi"
    synth.write_video(video, [synth.background(128, 64, seed=i) for i in range(6)])
    cfg = pipeline.PipelineConfig(video=str(video), out=str(tmp_path / "t.csv"),
                                  seats=str(seats), chunk_frames=4, progress=False)
    assert not pipeline.table_done(cfg)
    pipeline.run(cfg)
    assert pipeline.table_done(cfg)
    import dataclasses

    assert not pipeline.table_done(dataclasses.replace(cfg, max_frames=4))
    meta = tmp_path / "t.meta.json"
    meta.write_text(meta.read_text().replace('"teacher"', '"musician"'))
    assert not pipeline.table_done(cfg)
    pipeline.run(cfg)  # the CLI's rule: all parts exist, merged again
    assert pipeline.table_done(cfg)
    (tmp_path / "t.csv").write_text("frame\n")
    assert not pipeline.table_done(cfg)
