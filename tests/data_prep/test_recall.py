"""Acceptance (issue 13): 1920 x 960 videos built from real photos (skimage astronaut and LFW
faces) with four people, one straddling the ±180° seam, faces swaying 0.7 face widths: seat
discovery finds exactly the people within 2° (of each face's mean direction over the sampled
frames) and each person's face is picked in >= 80 % of frames (pick within half a face width of
the true face centre). Fast cases run by default; the whole grid is `slow` (and larger videos
are in `python -m experiments.video_recall`, docs/video.md)."""
import logging

import numpy as np
import pytest

from data_prep.gaze import table as gt
from data_prep.video import pipeline, scenes

FRAMES, DISCOVER = 10, 4


def _run_scene(tmp_path, face_deg, background, **kw):
    sc = scenes.table_scene(face_deg, background, frames=FRAMES, **kw)
    video = sc.write(tmp_path / "v.avi")
    out = tmp_path / "g.csv"
    pipeline.run(pipeline.PipelineConfig(video=video, out=str(out), progress=False,
                                         discover_frames=DISCOVER, facilitator_type="teacher"))
    table = gt.read_table(str(out))
    return sc, table, scenes.score_table(sc, table, scenes.sample_indices(FRAMES, DISCOVER))


def _check(score):
    assert score.num_seats == 4, score
    assert score.exact and score.seat_error_deg.max() <= 2.0, score.seat_error_deg
    assert score.recall.min() >= 0.8, score.recall
    assert score.wrong.max() <= 0.1, score.wrong


@pytest.mark.parametrize("face_deg, background", [(6, "brick"), (9, "plain")])
def test_people_found_and_faces_picked(tmp_path, face_deg, background):
    _, table, score = _run_scene(tmp_path, face_deg, background)
    _check(score)
    # The table's face columns say where: widths near the truth, a score, one track each.
    found = np.isfinite(table.face_box[..., 0])
    np.testing.assert_allclose(np.degrees(np.nanmedian(table.face_box[..., 2], axis=0)),
                               face_deg, rtol=0.25)
    assert (table.face_score[found] >= 0.5).all() and (table.face_score[~found] == 0).all()
    assert all(n <= 2 for n in table.extra["face_tracks"].values())


@pytest.mark.slow
@pytest.mark.parametrize("background", ["plain", "brick", "grass", "gravel"])
@pytest.mark.parametrize("face_deg", [6, 9, 20])
def test_recall_grid(tmp_path, face_deg, background):
    _check(_run_scene(tmp_path, face_deg, background)[2])


def test_static_faces_and_a_person_who_leaves(tmp_path, caplog):
    """20° faces that do not move; person 2 absent on frames 3..7 (the others stay): discovery still
    finds all four (seen in >= 30 % of the sampled frames), the absent frames have no pick."""
    with caplog.at_level(logging.INFO):
        sc, table, score = _run_scene(tmp_path, 20, "plain", moving=False,
                                      absent={2: range(3, 8)})
    assert score.exact and score.seat_error_deg.max() <= 2.0
    assert score.recall.min() >= 0.8 and score.wrong.max() <= 0.1
    found = np.isfinite(table.face_box[..., 0])
    assert not found[3:8, 2].any() and found[:3, 2].all()
    # Discovery printed the seats and wrote an editable seats file.
    assert "found 4 seat(s)" in caplog.text and "seats.json" in caplog.text
    assert "azimuth" in caplog.text and "seen in" in caplog.text
