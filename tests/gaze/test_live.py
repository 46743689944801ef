"""The live facilitator's tick (`ibc_jax.tasks.gaze.live`): training labels and features, the
executor, the rules (`rules`) and the whole-session measures (`session_metrics`), against hand
computations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.tasks.gaze import live, rules
from ibc_jax.tasks.gaze import session_metrics as sm
from ibc_jax.tasks.gaze.primitives import ShiftTiming, min_jerk
from ibc_jax.tasks.gaze.session import SessionStream

FPS = 30.0
A, B = np.array([0.3, -0.1]), np.array([-0.4, 0.05])


def stream_of(fac, speaking=None, faces=None, present=None):
    t = len(fac)
    faces = np.zeros((t, 5, 2)) if faces is None else faces
    present = np.zeros((t, 5)) if present is None else present
    return SessionStream(name="hand", label="teacher", fps=FPS, fac=np.asarray(fac, float),
                         fac_valid=np.ones(t), faces=faces, participants=np.zeros((t, 5, 2)),
                         present=present, gaze_valid=np.zeros((t, 5)),
                         speaking=np.zeros((t, 6)) if speaking is None else speaking)


def one_shift(t=80, onset=30, frames=12):
    """Fixation on A, a minimum-jerk shift to B over `frames` from `onset`, fixation on B."""
    tau = np.clip((np.arange(t) - onset) / frames, 0, 1)
    return A + (B - A) * min_jerk(tau)[:, None]


def test_fixation_targets_are_the_landing_point_lookahead_frames_ahead():
    fac = one_shift()
    labels = live.fixation_targets(stream_of(fac), lookahead_frames=3)
    # The shift's extent starts a frame or two before frame 30 (slow start): from a few frames
    # before that, the label is B; before, A.
    switch = np.flatnonzero(np.linalg.norm(labels - B, axis=-1) < 1e-9)[0]
    assert 24 <= switch <= 28
    np.testing.assert_allclose(labels[:switch], np.broadcast_to(A, (switch, 2)), atol=1e-9)
    np.testing.assert_allclose(labels[switch:], np.broadcast_to(B, (80 - switch, 2)), atol=1e-9)


def test_teacher_features_timers_by_hand():
    t = 40
    speaking = np.zeros((t, 6))
    speaking[10:, 2] = 1          # participant slot 1 (seat index 2) starts talking at frame 10
    fac = one_shift(t=t, onset=20, frames=10)
    feats = live.teacher_features(live.LiveConfig(clip_s=1.0), stream_of(fac, speaking))
    get = lambda name: live.LIVE_LAYOUT.get(feats, name)
    since = get("since_change")[:, 2]
    np.testing.assert_allclose(since[:10], 1.0)          # nothing has happened yet: full
    assert since[10] == 0.0
    np.testing.assert_allclose(since[11:20], np.arange(1, 10) / FPS, atol=1e-6)
    np.testing.assert_allclose(get("since_turn")[:, 0], since, atol=1e-6)
    np.testing.assert_allclose(get("gaze"), fac, atol=1e-6)
    shift = get("since_shift")[:, 0]
    fast = np.linalg.norm(np.diff(fac, axis=0), axis=-1) * FPS > 0.5
    assert (shift[1:][fast] == 0).all() and shift[-1] > 0
    assert feats.shape == (t, live.LIVE_LAYOUT.dim) == (t, 51)


def test_face_distance_is_the_heads_distance_to_each_present_face():
    t = 10
    faces = np.zeros((t, 5, 2))
    faces[:, 0], faces[:, 1], faces[:, 2] = [0.3, -0.1], [-1.0, 0.2], [2.0, 0.0]
    present = np.zeros((t, 5))
    present[:, :2] = 1                       # the third face is given but nobody sits there
    fac = np.broadcast_to(A, (t, 2))         # A = the first face: distance 0
    feats = live.teacher_features(live.LiveConfig(), stream_of(fac, faces=faces,
                                                               present=present))
    d = live.LIVE_LAYOUT.get(feats, "face_distance")
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(d[:, 1], np.hypot(1.3, 0.3), atol=1e-6)
    np.testing.assert_allclose(d[:, 2:], live.FAR_RAD, atol=1e-6)


def constant(target):
    return live.Selector(init=lambda key, feat: jnp.zeros(()),
                         propose=lambda c, feat, key: (jnp.asarray(target, jnp.float32), c))


def run(selector, fac_start, t, cfg=None):
    cfg = live.LiveConfig() if cfg is None else cfg
    stream = stream_of(np.broadcast_to(fac_start, (t, 2)))
    return live.session_runner(cfg, lambda _: selector)(None, stream, jax.random.key(0))


def test_the_executor_commits_to_a_minimum_jerk_shift_and_lands():
    cfg = live.LiveConfig()
    out = run(constant(B), A, 40, cfg)
    frames = ShiftTiming().frames(np.linalg.norm(B - A), FPS)      # 0.25 + 0.22 * 0.71 s
    k = np.arange(40)
    expected = A + (B - A) * min_jerk(np.clip(k / frames, 0, 1))[:, None]
    np.testing.assert_allclose(out["pos"], expected, atol=1e-5)
    assert out["launched"].sum() == 1 and out["launched"][0]
    assert out["shifting"][:int(np.ceil(frames))].all() and not out["shifting"][-1]
    np.testing.assert_allclose(out["target"][1:], np.broadcast_to(B, (39, 2)), atol=1e-6)
    # A proposal within launch_rad of the fixation moves nothing (left to the eyes).
    still = run(constant(A + 0.1), A, 20, cfg)
    np.testing.assert_allclose(still["pos"], np.broadcast_to(A, (20, 2)), atol=1e-6)
    assert not still["launched"].any()


def test_no_new_shift_before_the_minimum_dwell():
    """A selector that flips between A and B every frame: after each landing the head stays
    at least min_dwell_s before the next shift."""
    flip = live.Selector(init=lambda key, feat: jnp.zeros((), jnp.int32),
                         propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B),
                                                                 jnp.asarray(A)), c + 1))
    cfg = live.LiveConfig(min_dwell_s=0.5)
    out = run(flip, A, 150, cfg)
    landings = np.flatnonzero(out["shifting"][:-1] & ~out["shifting"][1:]) + 1
    launches = np.flatnonzero(out["launched"])
    assert len(launches) >= 3
    for land in landings:
        nxt = launches[launches >= land]
        if len(nxt):
            assert nxt[0] - land >= 0.5 * FPS - 1


def _stream_with_a_speaker(t=120, change=30):
    faces = np.zeros((t, 5, 2))
    faces[:, 0], faces[:, 1] = [0.4, 0.0], [-0.4, 0.0]
    present = np.zeros((t, 5))
    present[:, :2] = 1
    speaking = np.zeros((t, 6))
    speaking[:change, 1] = 1              # participant 0 talks, then participant 1
    speaking[change:, 2] = 1
    return stream_of(np.broadcast_to([0.4, 0.0], (t, 2)), speaking, faces, present)


def test_the_speaker_rules_turn_to_the_new_speaker_after_their_reaction():
    s = _stream_with_a_speaker()
    params = rules.RuleParams(away=jnp.array([0.0, -0.3]), away_fraction=jnp.float32(0.2),
                              dwell_s=jnp.array([1.0]), reaction_s=0.3, fps=FPS)
    cfg = live.LiveConfig()
    for name in ("current_speaker", "last_speaker"):
        out = live.session_runner(cfg, rules.rule_selector(name))(params, s, jax.random.key(0))
        launch = np.flatnonzero(out["launched"])
        assert launch.tolist() == [30 + 9], name     # 0.3 s after participant 1 started
        np.testing.assert_allclose(out["pos"][-1], [-0.4, 0.0], atol=1e-5)
    silent = dataclasses.replace(s, speaking=np.zeros_like(s.speaking))
    away = live.session_runner(cfg, rules.rule_selector("current_speaker"))(
        params, silent, jax.random.key(0))
    np.testing.assert_allclose(away["pos"][-1], [0.0, -0.3], atol=1e-5)   # nobody: away
    hold = live.session_runner(cfg, rules.rule_selector("last_speaker"))(
        params, silent, jax.random.key(0))
    np.testing.assert_allclose(hold["pos"][-1], [0.4, 0.0], atol=1e-5)    # nobody: hold


def test_random_dwell_draws_its_dwell_times():
    s = _stream_with_a_speaker(t=600)
    params = rules.RuleParams(away=jnp.array([0.0, -0.3]), away_fraction=jnp.float32(0.0),
                              dwell_s=jnp.array([0.5]), reaction_s=0.3, fps=FPS)
    out = live.session_runner(live.LiveConfig(), rules.rule_selector("random_dwell"))(
        params, s, jax.random.key(1))
    targets = {tuple(round(float(v), 3) for v in x) for x in out["target"]}
    assert targets <= {(0.4, 0.0), (-0.4, 0.0)} and len(targets) == 2
    assert 5 <= out["launched"].sum() <= 20      # a new draw every 0.5 s, half of them stay


def test_session_figures_by_hand():
    """Speaker 0 talks on frames 0–59, speaker 1 from 60; the gaze turns to speaker 1 with a
    0.4-s minimum-jerk shift starting at frame 75."""
    t = 180
    s = _stream_with_a_speaker(t=t, change=60)
    traj = np.broadcast_to([0.4, 0.0], (t, 2)).copy()
    tau = np.clip((np.arange(t) - 75) / 12, 0, 1)
    traj = traj + (np.array([-0.4, 0.0]) - traj) * min_jerk(tau)[:, None]
    fig = sm.session_figures(traj, s)
    reach = np.flatnonzero(np.linalg.norm(traj - [-0.4, 0.0], axis=-1) <= 0.25)[0]
    assert fig["turn_latency_median_s"] == pytest.approx((reach - 60) / FPS)
    assert fig["turns"] == 1 and fig["turns_missed"] == 0
    looking = np.linalg.norm(traj - [0.4, 0.0], axis=-1) <= 0.25
    on_speaker = np.where(np.arange(t) < 60, looking, ~looking & (np.arange(t) >= reach))
    assert fig["speaker_gaze"] == pytest.approx(on_speaker.mean(), abs=1 / t)
    assert fig["shifts_per_min"] == pytest.approx(1 / (t / FPS / 60))
    assert fig["shift_amplitude_median_rad"] == pytest.approx(0.8, abs=0.01)
    # Turns start on frames 0 and 60: the one onset lies in the 60 frames of their first
    # seconds, of 180 counted: lift (1 / 60) / (1 / 180) = 3.
    assert fig["turn_onset_lift"] == pytest.approx(3.0)
    cmp = sm.compare(fig, sm.session_figures(traj, s))
    assert cmp["amplitude_w1_rad"] == 0 and cmp["latency_w1_s"] == 0
    assert np.isnan(cmp["dwell_w1_s"])  # both fixations touch the ends: no whole dwell


def test_next_fixation_labels_by_hand():
    """Two shifts (A → B at 30, B → A at 70): on fixation A the label is B and the seconds to
    the first onset; on B, A and the seconds to the second; inside a shift and after the last
    one nothing is usable."""
    t = 120
    tau1 = np.clip((np.arange(t) - 30) / 10, 0, 1)
    tau2 = np.clip((np.arange(t) - 70) / 10, 0, 1)
    fac = A + (B - A) * min_jerk(tau1)[:, None] + (A - B) * min_jerk(tau2)[:, None]
    cfg = live.LiveConfig(target="next_fixation", onset_scale_s=0.1)
    labels, usable = live.training_targets(cfg, stream_of(fac))
    assert labels.shape == (t, 3) and cfg.act_dim == 3
    first_on = np.flatnonzero(~usable)[0]                 # the first shift's extent starts
    assert 27 <= first_on <= 30
    np.testing.assert_allclose(labels[:first_on, :2], np.broadcast_to(B, (first_on, 2)),
                               atol=1e-9)
    onset_s = cfg.onset_scale_s * np.sinh(labels[:first_on, 2])
    np.testing.assert_allclose(onset_s, (first_on - np.arange(first_on)) / FPS, atol=1e-9)
    on_b = np.flatnonzero(usable[first_on:])[0] + first_on
    np.testing.assert_allclose(labels[on_b:on_b + 20, :2], np.broadcast_to(A, (20, 2)),
                               atol=1e-9)
    assert not usable[80:].any()                          # no shift after the second
    # An onset proposal is due within a frame: launched; later: held.
    out = run(constant([B[0], B[1], cfg.encode_onset(0.5)]), A, 10, cfg)
    assert not out["launched"].any()
    out = run(constant([B[0], B[1], cfg.encode_onset(0.01)]), A, 10, cfg)
    assert out["launched"][0]


def test_a_shift_needs_confirm_frames_agreeing_proposals():
    """Stray proposals (B on every third frame, the current fixation otherwise) start a shift
    at once with `confirm_frames` = 1 and never with 2; a target proposed on two frames in a
    row is launched on the second."""
    stray = live.Selector(init=lambda key, feat: jnp.zeros((), jnp.int32),
                          propose=lambda c, feat, key: (jnp.where(c % 3 == 0, jnp.asarray(B),
                                                                  jnp.asarray(A)), c + 1))
    once = run(stray, A, 30, live.LiveConfig(confirm_frames=1))
    assert once["launched"][0]
    twice = run(stray, A, 30, live.LiveConfig(confirm_frames=2))
    assert not twice["launched"].any()
    steady = run(constant(B), A, 10, live.LiveConfig(confirm_frames=2))
    assert np.flatnonzero(steady["launched"]).tolist() == [1]


def _two_shifts(t=120):
    tau1 = np.clip((np.arange(t) - 30) / 10, 0, 1)
    tau2 = np.clip((np.arange(t) - 70) / 10, 0, 1)
    return A + (B - A) * min_jerk(tau1)[:, None] + (A - B) * min_jerk(tau2)[:, None]


def test_hazard_labels_by_hand():
    """*When*: 1 on the last fixation frame before each shift, 0 on the other fixation
    frames, nothing inside a shift; *where*: the next fixation's landing point on the last
    `where_frames` fixation frames before each shift, nothing elsewhere."""
    stream = stream_of(_two_shifts())
    on, off, _, _ = live._fixations(stream)
    assert len(on) == 2
    starts, usable = live.shift_starts(stream)
    assert starts.shape == (120, 1)
    np.testing.assert_array_equal(np.flatnonzero(starts[:, 0]), on - 1)
    inside = np.zeros(120, bool)
    for a, b in zip(on, off, strict=True):
        inside[a:b] = True
    np.testing.assert_array_equal(usable, ~inside)
    assert usable[on - 1].all()
    cfg = live.LiveConfig(target="hazard", where_frames=3)
    labels, usable = live.training_targets(cfg, stream)
    assert labels.shape == (120, 2) and cfg.act_dim == 2 and cfg.proposal_dim == 3
    expected = np.zeros(120, bool)
    for a in on:
        expected[a - 3:a] = True
    np.testing.assert_array_equal(usable, expected)
    np.testing.assert_allclose(labels[on[0] - 3:on[0]], np.broadcast_to(B, (3, 2)), atol=1e-9)
    np.testing.assert_allclose(labels[on[1] - 3:on[1]], np.broadcast_to(A, (3, 2)), atol=1e-9)


class _ConstantHazard:
    """A stand-in for a trained *when* agent: the same probability on every tick."""

    def __init__(self, p):
        self.p = p

    def act(self, state, feat, key=None):
        return jnp.full((1,), self.p, jnp.float32)


def test_the_hazard_selector_fires_at_the_when_models_rate_and_asks_where_only_then():
    """With a constant hazard p and a *where* model alternating between A and B, a shift
    starts on a fraction p of the fixating ticks (binomial, 4 σ), every firing tick launches
    one, and the *where* model is asked exactly once per shift."""
    alternate = live.Selector(
        init=lambda key, feat: jnp.zeros((), jnp.int32),
        propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B), jnp.asarray(A))
                                      .astype(jnp.float32), c + 1))
    cfg = live.LiveConfig(target="hazard", min_dwell_s=0.0)
    t = 6000
    for p in (0.02, 0.1):
        selector = live.hazard_selector(alternate, _ConstantHazard(p), None)
        stream = stream_of(np.broadcast_to(A, (t, 2)))
        runner = live.session_runner(cfg, lambda _, s=selector: s)
        out = runner(None, stream, jax.random.key(1))
        fixating = int((~out["shifting"]).sum() + out["launched"].sum())
        n = int(out["launched"].sum())
        sigma = np.sqrt(fixating * p * (1 - p))
        assert abs(n - p * fixating) <= 4 * sigma, (p, n, fixating)
        # The where model's carry counts its calls: one per launched shift (the same run:
        # the runner's keys).
        assert int(_final_state(cfg, selector, stream, jax.random.key(1)).selector[0]) == n


def test_rate_control_holds_the_launch_rate_whatever_the_starting_gain():
    """Started at a gain 3× too low or too high, the on-line rate control brings the launches
    per fixating tick to `launch_rate` (within 15 % over the last two thirds of the run, three
    keys), where the same gains left fixed miss it by a factor of 2 or more."""
    alternate = live.Selector(
        init=lambda key, feat: jnp.zeros((), jnp.int32),
        propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B), jnp.asarray(A))
                                      .astype(jnp.float32), c + 1))
    rate, p, t = 0.03, 0.03, 15000
    cfg = live.LiveConfig(target="hazard", min_dwell_s=0.0, launch_rate=rate, rate_tau_s=5.0)
    assert cfg.rate_control is not None and live.LiveConfig(target="hazard").rate_control is None
    stream = stream_of(np.broadcast_to(A, (t, 2)))

    def launch_rate(gain, control, key):
        selector = live.hazard_selector(alternate, _ConstantHazard(p), None, gain, control)
        out = live.session_runner(cfg, lambda _, s=selector: s)(None, stream, key)
        late = slice(t // 3, None)
        launched = out["launched"][late]
        return launched.sum() / ((~out["shifting"][late]).sum() + launched.sum())

    for gain in (1 / 3, 3.0):
        fixed = launch_rate(gain, None, jax.random.key(0))
        assert abs(np.log(fixed / rate)) > np.log(2), (gain, fixed)
        for k in range(3):
            held = launch_rate(gain, cfg.rate_control, jax.random.key(k))
            assert abs(held - rate) <= 0.15 * rate, (gain, k, held)


def _final_state(cfg, selector, stream, key):
    obs = live.LiveObs.from_stream(stream)
    first = jax.tree_util.tree_map(lambda x: x[0], obs)
    state = live.reset(cfg, selector, jnp.asarray(stream.fac[0], jnp.float32), first,
                       jax.random.fold_in(key, 2**31))

    def body(s, inputs):
        o, i = inputs
        return live.tick(cfg, selector, s, o, jax.random.fold_in(key, i))[0], None

    return jax.jit(lambda s: jax.lax.scan(body, s, (obs, jnp.arange(stream.num_frames)))[0])(
        state)


def test_face_candidates_with_warm_started_inference_are_refused():
    from types import SimpleNamespace

    warm = SimpleNamespace(config=SimpleNamespace(
        inference=SimpleNamespace(warm_start=object(), coherence=0.0)))
    with pytest.raises(ValueError, match="face_candidates"):
        live.agent_selector(warm, None, face_candidates=True)
    live.agent_selector(warm, None)          # without them: fine


def _feature_rows(gaze, faces, present):
    feat = np.zeros((len(gaze), live.LIVE_LAYOUT.dim), np.float32)
    for name, value in (("gaze", gaze), ("faces", faces.reshape(len(gaze), -1)),
                        ("present", present)):
        feat[:, live.LIVE_LAYOUT.slice(name)] = value
    return feat


def test_the_head_frame_sees_each_present_face_from_the_head_and_round_trips_the_labels():
    rng = np.random.default_rng(0)
    gaze, faces = rng.uniform(-1, 1, (4, 2)), rng.uniform(-1.5, 1.5, (4, 5, 2))
    present = np.array([[1, 1, 0, 1, 0]] * 4, np.float32)
    feat = _feature_rows(gaze, faces, present)
    seen = live.head_frame(feat)
    rel = live.LIVE_LAYOUT.get(seen, "faces").reshape(4, 5, 2)
    np.testing.assert_allclose(rel[:, [0, 1, 3]], faces[:, [0, 1, 3]] - gaze[:, None], atol=1e-6)
    assert (rel[:, [2, 4]] == 0).all()
    other = [n for n, _ in live.LIVE_LAYOUT.fields if n != "faces"]
    for name in other:                                   # everything else as it was
        np.testing.assert_array_equal(live.LIVE_LAYOUT.get(seen, name),
                                      live.LIVE_LAYOUT.get(feat, name))
    np.testing.assert_allclose(np.asarray(live.head_frame(jnp.asarray(feat))), seen, atol=1e-6)
    labels = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
    cfg = live.LiveConfig(target="hazard", where_frame="head")
    inputs, targets = live.where_pairs(cfg, feat, labels)
    np.testing.assert_allclose(targets + gaze, labels, atol=1e-6)
    np.testing.assert_array_equal(inputs, seen)
    world = live.where_pairs(live.LiveConfig(target="hazard"), feat, labels)
    assert world[0] is feat and world[1] is labels
    with pytest.raises(ValueError, match="where_frame"):
        live.LiveConfig(where_frame="robot")


def test_a_head_frame_selector_turns_the_agents_shift_into_a_world_target():
    """An agent that proposes its input's first face lands on that face in the world from
    any head position (the features it sees are the head's); one that proposes a constant
    c moves the head by c in the head frame and to c in the world frame."""
    from types import SimpleNamespace

    def stub(act):
        return SimpleNamespace(config=SimpleNamespace(), act=act)

    first_face = stub(lambda state, feat, key: live.LIVE_LAYOUT.get(feat, "faces")[:2])
    shift = jnp.asarray([0.2, -0.05], jnp.float32)
    constant_shift = stub(lambda state, feat, key: shift)
    rng = np.random.default_rng(1)
    faces = rng.uniform(-1.5, 1.5, (1, 5, 2))
    for gaze in ([0.0, 0.0], [0.7, -0.3], [-1.1, 0.2]):
        feat = jnp.asarray(_feature_rows(np.array([gaze]), faces, np.ones((1, 5)))[0])
        key = jax.random.key(0)
        for frame in ("world", "head"):
            sel = live.agent_selector(first_face, None, where_frame=frame)
            target, _ = sel.propose(sel.init(key, feat), feat, key)
            np.testing.assert_allclose(target, faces[0, 0], atol=1e-6)
        sel = live.agent_selector(constant_shift, None, where_frame="head")
        np.testing.assert_allclose(sel.propose(None, feat, key)[0], np.add(gaze, shift),
                                   atol=1e-6)
        sel = live.agent_selector(constant_shift, None)
        np.testing.assert_allclose(sel.propose(None, feat, key)[0], shift, atol=1e-6)
