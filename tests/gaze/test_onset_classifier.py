"""`experiments.gaze.onset_classifier`: the crossing-frame classifier and its stopping rule."""

import jax
import numpy as np

from experiments.gaze import onset_classifier as oc
from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.episodes import Episodes


def _episodes(goals):
    """Episodes at rest on (0, 0) whose goal is `goals [E, 2]`, reached by a step on frame 30."""
    goals = np.asarray(goals, float)
    fac = np.zeros((len(goals), 50, 2))
    fac[:, 30:] = goals[:, None]
    e = len(goals)
    return Episodes(fac=fac, vel=np.zeros_like(fac), participants=np.zeros((e, 50, 5, 2)),
                    mask=np.ones((e, 5), bool), session=np.array(["s"] * e),
                    facilitator_type=np.array(["teacher"] * e), start=np.zeros(e, int),
                    fps=30.0)


def test_stopping_rule_launches_on_the_first_frame_whose_cdf_reaches_the_threshold():
    rng = np.random.default_rng(0)
    e, k, c = 6, 49, oc.NUM_CLASSES
    logits = rng.normal(size=(e, k, c)) * 2
    log_probs = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    half = np.array([0.0, 3.0, 4.4, 7.6, 10.0, 60.0])
    for th in (0.3, 0.5, 0.8):
        got = oc.stopping_onsets(log_probs, half, th)
        for i in range(e):   # a hand loop over the frames
            want = 99.0
            for j in range(k):
                upto = min(j + int(np.round(half[i])), c - 1)
                if np.exp(log_probs[i, j, :upto + 1]).sum() >= th:
                    want = float(j)
                    break
            assert got[i] == want, (th, i, got[i], want)


def test_a_certain_classifier_launches_half_a_shift_before_its_crossing():
    # Every frame's distribution puts all its mass on frame 30: the launch is 30 - d/2.
    log_probs = np.full((3, 49, oc.NUM_CLASSES), -1e9)
    log_probs[..., 30] = 0.0
    half = np.array([4.0, 6.0, 9.0])
    assert np.array_equal(oc.stopping_onsets(log_probs, half, 0.5), [26.0, 24.0, 21.0])


def test_one_shift_crosses_half_way_where_it_is_timed():
    eps = _episodes([[0.3, 0.0], [0.0, -0.6], [0.8, 0.4]])
    crossing = np.array([20.0, 25.0, 33.0])
    half = oc.durations(eps) / 2
    path = oc.one_shift(eps, crossing - half, sigma=0.0)
    got = metrics.crossing_frame(path, eps.goal)
    assert np.all(np.abs(got - crossing) <= 1), (got, crossing)
    assert np.allclose(path[:, 0], eps.fac[:, 0]) and np.allclose(path[:, -1], eps.goal)


def test_a_late_launch_still_lands_by_the_last_frame():
    eps = _episodes([[0.9, 0.0]])
    path = oc.one_shift(eps, np.array([99.0]), sigma=0.0)
    assert np.allclose(path[0, -1], eps.goal[0], atol=1e-9)


def test_crossing_classes_are_the_metric_s_crossing_frames():
    eps = _episodes([[0.3, 0.0], [0.0, 0.0]])
    assert list(oc.crossing_classes(eps)) == [30, 50]   # a goal on the start never crosses


def test_the_classifier_learns_a_deterministic_onset_of_the_observation():
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(4096, 3)).astype(np.float32)
    labels = np.where(obs[:, 0] > 0, 10, 35).astype(np.int32)
    weights = np.ones(len(labels))
    apply, losses = oc.train(obs, labels, weights, jax.random.PRNGKey(0), steps=400, batch=256,
                             width=32)
    test = rng.normal(size=(512, 3)).astype(np.float32)
    pred = np.asarray(apply(test)).argmax(-1)
    assert np.mean(pred == np.where(test[:, 0] > 0, 10, 35)) > 0.95
    assert losses[-50:].mean() < 0.2 * losses[:50].mean()


def test_weights_decide_which_pairs_the_classifier_fits():
    # Observations that say nothing, two labels: the heavier pairs win the argmax.
    obs = np.random.default_rng(2).normal(size=(2000, 2)).astype(np.float32)
    labels = np.where(np.arange(2000) % 2 == 0, 5, 40).astype(np.int32)
    weights = np.where(labels == 40, 3.0, 1.0)
    apply, _ = oc.train(obs, labels, weights, jax.random.PRNGKey(0), steps=600, batch=256,
                        width=16)
    p = np.exp(np.asarray(apply(obs))).mean(0)
    assert p.argmax() == 40 and 0.65 < p[40] < 0.85   # 3 / (3 + 1) = 0.75


def test_summary_averages_folds_then_labels():
    def row(r2):
        return {k: r2 for k in oc.KEYS}
    per_label = {"a": [{"x": row(0.2)}, {"x": row(0.4)}], "b": [{"x": row(0.9)}]}
    lines = oc.summary(per_label, "title")
    assert lines[0] == "title"
    assert lines[-1].startswith("| x | 0.600 / 0.600 | 0.60 |")   # (0.3 + 0.9) / 2


def test_cell_rows_on_simulated_sessions_score_every_policy_on_both_sets():
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import make_episodes
    from experiments.configs import gaze_designs

    train_eps, _ = make_episodes(simulate_session(SimConfig(num_frames=1500), seed=3)[0],
                                 stride=10)
    test_eps, _ = make_episodes(simulate_session(SimConfig(num_frames=900), seed=4)[0],
                                stride=10)
    design = gaze_designs.get("decisive_medoid_mode").gaze
    rows = oc.cell_rows(design, train_eps, test_eps, seeds=[0], steps=50, batch=64, width=16,
                        thresholds=[0.5], fit_eps=train_eps.take(np.arange(20)))
    assert set(rows) == {"a shift timed on the training episodes' median crossing",
                         "a shift timed on the human's own crossing (oracle)",
                         "classifier, P >= 0.5, seed 0",
                         "classifier, P >= 0.5, seed 0 (training episodes)"}
    oracle = rows["a shift timed on the human's own crossing (oracle)"]
    assert oracle["timing_mae_frames"] <= 1.5 < rows[
        "a shift timed on the training episodes' median crossing"]["timing_mae_frames"]
    for r in rows.values():
        assert r["asm"] == 1.0 and np.isfinite(r["r2_pitch"])
    assert rows["classifier, P >= 0.5, seed 0 (training episodes)"]["timing_episodes"] <= 20


def test_relative_features_drop_every_absolute_direction():
    from experiments.configs import gaze_designs

    layout = gaze_designs.get("decisive_medoid_mode").gaze.layout
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(7, 2 * layout.dim))
    turned = obs.copy()
    for h in range(2):   # every absolute direction turned by the same angle
        for name in ("gaze", "goal"):
            sl = layout.slice(name)
            turned[:, h * layout.dim + sl.start:h * layout.dim + sl.stop] += [0.4, -0.1]
    a = oc.relative_features(obs, layout)
    assert np.allclose(a, oc.relative_features(turned, layout))
    x = obs[:, layout.dim:]
    newest = a[:, a.shape[1] // 2:]
    assert np.allclose(newest[:, :2], layout.get(x, "goal") - layout.get(x, "gaze"))
    assert np.allclose(newest[:, -1:], layout.get(x, "speech_age"))
    dropped = oc.relative_features(obs, layout, participants=False)
    assert a.shape[1] - dropped.shape[1] == 2 * layout.get(x, "participants").shape[1]


def test_extra_sessions_are_other_conversations_of_the_corpus_layouts():
    from data_prep.gaze.simulator import CORPUS, default_corpus

    extra = oc.extra_sessions(seed=1, num_frames=600, stride=50, max_gap=5)
    assert set(extra) == {ft for _, _, ft in CORPUS}
    assert sum(len(v) for v in extra.values()) == len(CORPUS)
    own = next(default_corpus(600, seed=0))[1]
    other = next(default_corpus(600, seed=1))[1]
    assert own.num_people == other.num_people and not np.allclose(own.yaw, other.yaw)


def test_the_corpus_own_seed_is_refused_as_extra_sessions():
    import pytest

    from ibc_jax.errors import UserError

    assert oc.corpus_seeds(["1", " 3"]) == [1, 3] and oc.corpus_seeds([]) == []
    for bad in ("0", "-2", "x"):
        with pytest.raises(UserError, match=f"--extra_corpus_seeds: '{bad}'"):
            oc.corpus_seeds([bad])


def test_extra_sessions_are_the_pipeline_s_extra_training_episodes(tmp_path):
    """The classifier draws its extra sessions from the simulator directly; the pipeline
    (`task.extra_corpus_seeds`) reads the same episodes back from their tables' shards."""
    from experiments.configs import gaze
    from experiments.gaze import pipeline
    from experiments.gaze.settings import TaskSettings

    c = gaze.get_config("run").task
    c.corpus_dir, c.data_dir = str(tmp_path / "corpus"), str(tmp_path / "tfds")
    c.num_frames, c.extra_corpus_seeds = 450, (1,)
    s = TaskSettings.from_config(c)
    shards = pipeline.extra_episodes(pipeline.extra_builders(s), "teacher")
    direct = oc.extra_sessions(1, s.num_frames, s.stride, s.max_gap)["teacher"]
    a, b = Episodes.concatenate(shards), Episodes.concatenate(direct)
    order = np.lexsort((a.start, a.session))
    assert len(a) == len(b) > 0 and list(a.session[order]) == list(b.session)
    assert all(str(n).endswith("@seed1") for n in b.session)
    np.testing.assert_array_equal(a.start[order], b.start)
    # The shards are read from the tables, which hold angles to 6 decimals (rad): directions
    # agree to 1e-6 rad, velocities (frame differences × fps) to 2e-6 × fps rad/s.
    for field in ("fac", "participants", "faces"):
        np.testing.assert_allclose(getattr(a, field)[order], getattr(b, field), atol=1e-6)
    np.testing.assert_allclose(a.vel[order], b.vel, atol=2e-6 * b.fps)
    np.testing.assert_array_equal(a.frame_mask[order], b.frame_mask)


def _table_with_a_shift_and_turns(t=120, fps=10.0):
    """Facilitator (person 0) at rest but for one step on frame 20; person 1 speaks from frame
    0, person 2 from frame 30, person 1 again from frame 50."""
    from data_prep.gaze.table import GazeTable

    p = 3
    yaw = np.zeros((t, p))
    yaw[20:, 0] = 0.4
    speaking = np.zeros((t, p), bool)
    speaking[0:30, 1], speaking[30:50, 2], speaking[50:, 1] = True, True, True
    return GazeTable(yaw=yaw, pitch=np.zeros((t, p)), valid=np.ones((t, p), bool),
                     confidence=np.ones((t, p)), fps=fps, facilitator_person=0,
                     facilitator_type="teacher", seat_azimuths_rad=np.array([0.0, 2.0, -2.0]),
                     name="hand", speaking=speaking)


def test_history_tracks_count_the_seconds_since_the_head_moved_and_the_turn_began_by_hand():
    tr = oc.history_tracks(_table_with_a_shift_and_turns(), clip_s=5.0)
    t = np.arange(120)
    np.testing.assert_allclose(tr["shift"], np.minimum(np.where(t < 20, t, t - 20) / 10, 5.0))
    last_turn = np.where(t < 30, 0, np.where(t < 50, 30, 50))
    np.testing.assert_allclose(tr["turn"], np.minimum((t - last_turn) / 10, 5.0))


def test_history_features_read_each_episodes_first_frame():
    tracks = {"a": {"shift": np.arange(100) / 10.0, "turn": np.full(100, 2.0)},
              "b@seed1": {"shift": np.zeros(100), "turn": np.arange(100) / 20.0}}
    eps = _episodes([[0.3, 0.0]] * 3)
    eps.session, eps.start = np.array(["a", "b@seed1", "a"]), np.array([5, 40, 60])
    eps.speaking = np.zeros((3, 50, 6))
    got = oc.history_features(eps, tracks, ("shift", "turn"), clip_s=8.0)
    shift, turn = np.array([0.5, 0.0, 6.0]), np.array([2.0, 2.0, 2.0])
    want = np.stack([shift / 8, np.log(shift + 1 / 30), turn / 8, np.log(turn + 1 / 30)], -1)
    np.testing.assert_allclose(got, want)
    assert oc.history_features(eps, tracks, ()).shape == (3, 0)
    # The features join every frame's observation of their episode.
    from experiments.configs import gaze_designs

    design = gaze_designs.get("decisive_medoid_mode").gaze
    plain = oc.observations(design, eps, "design")
    joined = oc.observations(design, eps, "design", got)
    assert joined.shape == (plain.shape[0], plain.shape[1] + 4)
    np.testing.assert_allclose(joined[:, :plain.shape[1]], plain)
    np.testing.assert_allclose(joined[49:98, plain.shape[1]:], np.repeat(got[1:2], 49, 0),
                               rtol=1e-6)


def test_cell_rows_train_on_the_history_before_frame_zero():
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import make_episodes
    from experiments.configs import gaze_designs

    tables = [simulate_session(SimConfig(num_frames=n), seed=s, name=f"s{s}")[0]
              for n, s in ((1500, 3), (900, 4))]
    tracks = {t.name: oc.history_tracks(t) for t in tables}
    train_eps, test_eps = (make_episodes(t, stride=10)[0] for t in tables)
    design = gaze_designs.get("decisive_medoid_mode").gaze
    rows = oc.cell_rows(design, train_eps, test_eps, seeds=[0], steps=50, batch=64, width=16,
                        thresholds=[0.5], history=(("shift", "turn"), tracks))
    r = rows["classifier, P >= 0.5, seed 0"]
    assert r["asm"] == 1.0 and np.isfinite(r["r2_pitch"]) and np.isfinite(r["final_loss"])
    # The simulator's head moved fast within 8 s of most episodes' first frame.
    h = oc.history_features(train_eps, tracks, ("shift",))
    assert 0 < np.mean(h[:, 0] < 1) and h[:, 0].min() >= 0 and h[:, 0].max() <= 1
