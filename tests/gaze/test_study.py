import numpy as np

from experiments.gaze import study


def _row(design, agent, fold, label, **kw):
    base = {k: 0.5 for k, _ in study.COLUMNS}
    base.update(dict(design=design, agent=agent, fold=fold, facilitator_type=label,
                     train_s=10.0, eval_s=2.0, sparc_pitch_human=-3.0, sparc_yaw_human=-2.8,
                     speaker_gaze_human=0.6, shifts_per_episode_human=1.07,
                     sparc_joined_yaw_human=-45.0))
    base.update(kw)
    return base


def test_summarise_averages_types_and_sums_seconds():
    rows = [_row("decisive", "ibc", 0, "teacher", r2_pitch=0.4, timing_mae_frames=10.0),
            _row("decisive", "ibc", 0, "musician", r2_pitch=0.6, timing_mae_frames=12.0),
            _row("scripted", "ramp", 0, "teacher")]
    s = study.summarise(rows)
    assert list(s) == [("decisive", "ibc", 0)]          # scripted rows are not designs
    v = s[("decisive", "ibc", 0)]
    assert np.isclose(v["r2_pitch"], 0.5) and np.isclose(v["timing_mae_frames"], 11.0)
    assert v["train_s"] == 20.0 and v["eval_s"] == 4.0 and v["types"] == 2


def test_markdown_shows_the_timing_error_beside_the_constant_and_dashes_for_old_rows():
    new = _row("decisive", "ibc", 0, "teacher", timing_mae_frames=11.9,
               timing_constant_mae_frames=12.3)
    old = _row("paper", "ibc", 0, "teacher")
    del old["timing_mae_frames"], old["timing_constant_mae_frames"]  # rows made before timing
    lines = study.markdown([new, old]).splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert "timing MAE frames (constant's)" in header
    col = header.index("timing MAE frames (constant's)")
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")]
             for ln in lines[2:]}
    assert cells["decisive"][col] == "11.9 (12.3)"
    assert cells["paper"][col] == "– (–)"
    assert all(len(c) == len(header) for c in cells.values())
