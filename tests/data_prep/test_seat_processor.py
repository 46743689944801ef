"""data_prep/video/seat_processor.py: one frame's seat views, faces, tracks and face crops."""

import numpy as np
import pytest

from data_prep.video import equirect as eq
from data_prep.video import faces, seat_discovery, seat_faces
from data_prep.video.decode import VideoError
from data_prep.video.seat_processor import SeatProcessor
from tests.data_prep import synth

W, H = 512, 256
AZ = [-100.0, -10.0, 80.0]
EL = [0.0, 10.0, 20.0]


@pytest.fixture(scope="module")
def setup():
    detector = faces.HaarDetector()
    frames = [synth.frame_with_faces(W, H, AZ, EL, seed=s) for s in (1, 2)]
    seats, _ = seat_discovery.discover_seats(frames, detector, facilitator_type="teacher")
    return detector, frames, seats


def test_each_seat_finds_its_own_face_and_crops_it_at_the_face_size(setup):
    detector, frames, seats = setup
    proc = SeatProcessor(seats, W, H, detector, 75.0, 1.3, 64)
    out = proc.detect(frames[0])
    assert len(out) == seats.num == 3
    for i, d in enumerate(out):
        assert d is not None
        pick, crop = d
        # the pick lies where the face was drawn, and the crop is the estimator's input size
        assert np.rad2deg(abs(eq.wrap_angle(pick.theta - seats.azimuths_rad[i]))) < 3.0
        assert crop.shape == (64, 64, 3) and crop.dtype == np.uint8
    crops = proc.seat_crops(frames[0])
    assert len(crops) == 3 and all(c.ndim == 3 for c in crops)


def test_tracks_carry_over_frames_and_reset_starts_them_again(setup):
    detector, frames, seats = setup
    proc = SeatProcessor(seats, W, H, detector, 75.0, 1.3, 64)
    first = [d[0].track for d in proc.detect(frames[0])]
    assert first == [0, 0, 0] and [d[0].track for d in proc.detect(frames[1])] == first
    # Faces lost for longer than a track coasts come back as new tracks ...
    for _ in range(seat_faces.COAST_FRAMES + 1):
        assert proc.detect(synth.background(W, H, 3)) == [None] * 3
    assert [d[0].track for d in proc.detect(frames[0])] == [1, 1, 1]
    # ... and after `reset` (each chunk starts with one) the tracks start again from 0.
    proc.reset()
    assert [d[0].track for d in proc.detect(frames[0])] == [0, 0, 0]


def test_no_face_is_none_and_a_frame_of_another_size_is_refused(setup):
    detector, _, seats = setup
    proc = SeatProcessor(seats, W, H, detector, 75.0, 1.3, 64, source="s.mp4")
    assert proc.detect(synth.background(W, H, 3)) == [None, None, None]
    with pytest.raises(VideoError, match=r"--video 's\.mp4': frame size 256x128 changed "
                                         r"mid-video \(was 512x256\)"):
        proc.detect(synth.background(W // 2, H // 2, 3))
