"""Acceptance (issue 13): a table from a video with 80 % face coverage yields >= 70 % of its
candidate episodes with the lenient rule (`make_episodes(..., require_participants=False)`),
where the paper rule (every person valid on every frame) keeps few. ~20 s here, so `slow`; the
same rule on a hand-made table with this coverage is in tests/gaze/test_episodes.py."""
import numpy as np
import pytest

from data_prep.gaze import table as gt
from data_prep.gaze.windows import make_episodes
from data_prep.video import pipeline, scenes

T = 110


def _absences(rng, total, runs):
    """Random non-overlapping absence runs with lengths drawn from `runs` (frames)."""
    out = set()
    for n in runs:
        for _ in range(100):
            s = int(rng.integers(0, total - n))
            if not out & set(range(s - 1, s + n + 1)):
                out |= set(range(s, s + n))
                break
    return out


@pytest.mark.slow
def test_eighty_percent_coverage_keeps_most_episodes(tmp_path):
    rng = np.random.default_rng(3)
    absent = {0: _absences(rng, T, [1, 2, 1, 2]),                 # facilitator: flickers
              1: _absences(rng, T, [10, 14]),                     # participants turn away
              2: _absences(rng, T, [12, 12]), 3: _absences(rng, T, [9, 8, 7])}
    sc = scenes.table_scene(20, "plain", width=640, frames=T, absent=absent, seam=False)
    video = sc.write(tmp_path / "v.avi")
    out = tmp_path / "g.csv"
    pipeline.run(pipeline.PipelineConfig(video=video, out=str(out), progress=False,
                                         discover_frames=4, facilitator_type="teacher"),
                 gaze_estimator=lambda f: (np.zeros(len(f)), np.zeros(len(f))))
    table = gt.read_table(str(out))
    assert 0.75 <= table.valid.mean() <= 0.85, table.extra["coverage"]
    eps, counts = make_episodes(table, require_participants=False)
    paper, paper_counts = make_episodes(table)
    assert counts["candidates"] == 7
    assert counts["kept"] >= 0.7 * counts["candidates"], counts
    assert paper_counts["kept"] <= 0.3 * paper_counts["candidates"], paper_counts
    # Missing participants are flagged per frame and zeroed, not dropped.
    assert counts["masked_participant_frames"] > 0
    assert (eps.participants[eps.frame_mask == 0] == 0).all()
