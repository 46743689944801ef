"""The whole-session evaluation (`experiments.gaze.live_eval`): the hazard gain's calibration,
the members' seeds, and a tiny end to end run (slow: training and the whole-session scans)."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from experiments.gaze import live_eval, live_report


class _Stub:
    """Stand-ins for trained agents: a *when* model of constant probability `p`, a *where*
    model that always proposes the other of two faces (every firing tick launches a shift)."""

    def __init__(self, p=None):
        self.p, self.config = p, None

    def act(self, state, feat, key=None):
        import jax.numpy as jnp

        from ibc_jax.tasks.gaze import live

        if self.p is not None:
            return jnp.full((1,), self.p, jnp.float32)
        gaze = live.LIVE_LAYOUT.get(feat, "gaze")
        return jnp.where(gaze[0] > 0, jnp.array([-0.4, 0.0]), jnp.array([0.4, 0.0]))


def test_the_hazard_gain_makes_the_robot_shift_as_often_as_the_human():
    """Too low a hazard gets a gain > 1, too high one < 1, and after calibration the robot's
    shifts per minute on the calibration frames are within 15 % of the human's."""
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import session_stream
    from ibc_jax.tasks.gaze import live, selectors
    from ibc_jax.tasks.gaze import session_metrics as sm

    table, _ = simulate_session(SimConfig(num_people=4, num_frames=18000), seed=3)
    stream = session_stream(table)
    ok = stream.fac_valid.astype(bool)
    human = sm.session_figures(stream.fac, stream, ok)["shifts_per_min"]
    cfg = live.LiveConfig(target="hazard", launch_rad=0.05, min_dwell_s=0.0)
    for p, direction in ((0.01, 1), (0.06, -1)):
        out = live_eval.calibrate_hazard(cfg, _Stub(), _Stub(p), {"where": 0, "when": 0},
                                         [stream], seed=0, frames=18000, rounds=3)
        assert np.sign(np.log(out.hazard_gain)) == direction, (p, out.hazard_gain)
        runs = live_eval.evaluate(out, selectors.learned_selector(_Stub(), _Stub(p), out),
                                  {"where": 0, "when": 0}, [stream], 0)
        robot = sm.session_figures(runs[stream.name]["pos"], stream, ok)["shifts_per_min"]
        assert abs(robot - human) <= 0.15 * human, (p, robot, human)
        assert out.launch_rate == 0.0 and out.rate_control is None


def test_the_calibrated_launch_rate_held_on_line_matches_the_human():
    """With rate control on, calibration also returns the launch rate it aims at; the robot
    run live with that rate held on line, its gain started at 1 under a hazard too low for the
    human's rate, shifts within 15 % as often as the human; the same hazard at a fixed gain
    of 1 misses by more than 30 %."""
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import session_stream
    from ibc_jax.tasks.gaze import live, selectors
    from ibc_jax.tasks.gaze import session_metrics as sm

    table, _ = simulate_session(SimConfig(num_people=4, num_frames=18000), seed=3)
    stream = session_stream(table)
    ok = stream.fac_valid.astype(bool)
    human = sm.session_figures(stream.fac, stream, ok)["shifts_per_min"]
    cfg = live.LiveConfig(target="hazard", launch_rad=0.05, min_dwell_s=0.0, rate_tau_s=20.0)
    p = 0.01
    out = live_eval.calibrate_hazard(cfg, _Stub(), _Stub(p), {"where": 0, "when": 0},
                                     [stream], seed=0, frames=6000, rounds=2)
    assert 0 < out.launch_rate < 0.5 and out.rate_control is not None, out
    shifts = {}
    for name, c in (("held", dataclasses.replace(out, hazard_gain=1.0)),
                    ("fixed", dataclasses.replace(out, hazard_gain=1.0, rate_tau_s=0.0))):
        runs = live_eval.evaluate(c, selectors.learned_selector(_Stub(), _Stub(p), c),
                                  {"where": 0, "when": 0}, [stream], 1)
        shifts[name] = sm.session_figures(runs[stream.name]["pos"], stream,
                                          ok)["shifts_per_min"]
    assert abs(shifts["held"] - human) <= 0.15 * human, (shifts, human)
    assert abs(shifts["fixed"] - human) > 0.3 * human, (shifts, human)


def test_member_seeds_of_different_training_seeds_never_overlap():
    seen = set()
    for seed in range(4):
        members = live_eval.member_seeds(seed, 2)
        assert len(members) == 2 and not seen & set(members)
        seen |= set(members)
    assert live_eval.member_seeds(0, 1) == [0] and live_eval.member_seeds(3, 1) == [3]
    with pytest.raises(live_eval.UserError, match="where_members"):
        live_eval.train_where(None, None, [], 1, 0, 0, "runs", "cell")


@pytest.mark.slow
def test_live_eval_end_to_end(tmp_path):
    from experiments.configs import gaze_live

    cfg = gaze_live.get_config("run")
    t = cfg.task
    t.corpus_dir, t.runs_dir = str(tmp_path / "corpus"), str(tmp_path / "runs")
    t.results_dir = str(tmp_path / "results")
    t.num_frames, t.labels, t.folds = 1800, "teacher", (0,)
    t.clip_start_s, t.clip_seconds = 10.0, 5.0
    for agent in (cfg.ibc, cfg.mse, cfg.when):
        agent.train.num_steps, agent.train.checkpoint_every, agent.train.log_every = 30, 30, 10
        agent.network.width = 16
    cfg.ibc.inference.num_action_samples = 64
    out = live_eval.run(cfg, progress=False)
    files = set(os.listdir(t.results_dir))
    assert set(live_eval.RESULT_FILES) <= files
    rows = [json.loads(line) for line in open(os.path.join(t.results_dir, "rows.jsonl"))]
    policies = {r["policy"] for r in rows}
    assert policies == set(live_report.POLICIES)
    assert len(rows) == len(out["rows"])
    for r in rows:
        assert 0.0 <= r["speaker_gaze"] <= 1.0 and r["minutes"] > 0
        # the human's figures are the same for every policy on one session
        assert r["speaker_gaze_human"] == pytest.approx(rows[0]["speaker_gaze_human"])
    md = open(os.path.join(t.results_dir, "sessions.md")).read()
    assert "| average | ibc |" in md and "| target (IBC, averaged over types) |" in md
    for name in ("facilitator.json", "state.msgpack", "when.msgpack"):   # the hazard design
        assert os.path.exists(os.path.join(t.runs_dir, "export", "teacher_fold0", name))
    meta = json.load(open(os.path.join(t.runs_dir, "export", "teacher_fold0",
                                       "facilitator.json")))
    assert meta["members"] == t.where_members == 2     # the default *where* ensemble
    assert out["replay"]["exit_code"] == 0 and np.isfinite(out["replay"]["max_gap_rad"])
