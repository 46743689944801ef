"""Decisive shifts: the training targets of the `"shift"` action, the speech-age cue and the
policy that executes the plans (`ibc_jax.tasks.gaze.shifts`, `.policy.shift_policy`)."""

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.windows import make_episodes
from ibc_jax import rollout
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import design as gd
from ibc_jax.tasks.gaze import primitives, shifts
from ibc_jax.tasks.gaze.env import ENV, GazeParams, make_rollouts
from ibc_jax.tasks.gaze.observation import episode_observations, speech_age_fraction
from ibc_jax.tasks.gaze.policy import AT_GOAL, design_policy

FPS = 30.0
SHIFT = gd.GazeDesign(action="shift", shifts=2, asinh_scale=0.02, time_to_go=True,
                      speaking=True, speech_age=True, feedback=False)


@pytest.fixture(scope="module")
def episodes():
    table, _ = simulate_session(SimConfig(num_people=6, num_frames=1200), seed=11)
    eps, _ = make_episodes(table, stride=30)
    return eps.take(np.arange(4))


def two_shifts():
    """One hand-made episode `[1, 50, 2]`: at (0, 0) until a 9-frame minimum-jerk shift to
    (0.5, 0) starting at step 10, then one of 9 frames to (0.5, −0.45) from step 30."""
    k = np.arange(50)
    x = np.zeros((50, 2))
    x[:, 0] = 0.5 * primitives.min_jerk((k - 10) / 9)
    x[:, 1] = -0.45 * primitives.min_jerk((k - 30) / 9)
    return x[None]


def test_targets_of_a_hand_made_episode():
    fac = two_shifts()
    on, off = primitives.shift_extents(fac[0], FPS)
    assert list(on) == [10, 30] and list(off) == [19, 39]   # the slow ends belong to the shift
    p = shifts.plans(fac, FPS)
    np.testing.assert_allclose(p[0], [10, 0.5, 0.0, 30], atol=1e-9)
    t = shifts.targets(fac, FPS, shifts=2)
    assert t.shape == (1, 49, 4)
    np.testing.assert_allclose(t[0, 0], [10, 0.0, 0.45, 30], atol=1e-9)  # L1 − goal
    np.testing.assert_allclose(t[0, 25], [-15, 0.0, 0.45, 5], atol=1e-9)  # overdue: < 0
    np.testing.assert_allclose(shifts.targets(fac, FPS, shifts=1)[0, 7], [3.0])
    # No shift: the onsets are censored past the episode, the landing is the goal.
    still = np.full((1, 50, 2), 0.2)
    np.testing.assert_allclose(shifts.plans(still, FPS)[0], [60, 0.2, 0.2, 60])
    np.testing.assert_allclose(shifts.targets(still, FPS, 2)[0, 48], [12, 0, 0, 12])
    # One shift: no second onset.
    one = fac.copy()
    one[0, :, 1] = 0.0
    np.testing.assert_allclose(shifts.plans(one, FPS)[0], [10, 0.5, 0.0, 60], atol=1e-9)


def test_encode_decode_round_trip_and_training_pairs(episodes):
    a = np.array([[-12.0, 0.001, -0.4, 33.0], [60.0, 0.0, 0.0, 60.0]])
    u = shifts.encode(a, 0.02)
    np.testing.assert_allclose(u[0], [-12 / 49, 0.02 * np.arcsinh(0.05), -0.02 * np.arcsinh(20),
                                      33 / 49])
    np.testing.assert_allclose(shifts.decode(u, 0.02), a, atol=1e-12)
    np.testing.assert_allclose(shifts.decode(shifts.encode(a[:, :1], 0.02), 0.02), a[:, :1])
    pairs, env = gd.training_data(SHIFT, episodes)
    assert pairs["observation"].shape == (4 * 49, 2 * SHIFT.layout.dim) and SHIFT.layout.dim == 29
    assert pairs["action"].shape == (4 * 49, 4) and env.shape == (4 * 50, 2)
    np.testing.assert_allclose(shifts.decode(pairs["action"].astype(float), 0.02),
                               shifts.targets(episodes.fac, FPS, 2).reshape(-1, 4), atol=1e-5)
    # Open loop: every frame shows the start gaze and no velocity.
    obs = pairs["observation"].reshape(4, 49, -1)
    np.testing.assert_allclose(obs[:, :, :2], np.repeat(episodes.fac[:, :1], 49, 1), atol=1e-6)
    np.testing.assert_array_equal(obs[:, :, 2:4], 0.0)


def test_speech_age_by_hand_and_in_the_env(episodes):
    spk = np.zeros((50, 6))
    spk[5:, 1] = 1.0                      # participant 1 starts speaking at frame 5 ...
    spk[20:, 1], spk[20:, 0] = 0.0, 1.0   # ... the facilitator takes over at frame 20
    age = speech_age_fraction(spk, np.arange(50), 49) * 49
    np.testing.assert_allclose(age[[0, 3, 5, 10, 19, 20, 25, 49]], [0, 3, 0, 5, 14, 0, 5, 29])
    np.testing.assert_allclose(float(speech_age_fraction(jnp.asarray(spk), jnp.asarray(10), 49,
                                                         xp=jnp)) * 49, 5.0, rtol=1e-6)
    # The env shows the same cue as the training pairs.
    pairs, env_actions = gd.training_data(SHIFT, episodes)
    params = GazeParams.create(episodes, env_actions, action_kind="setpoint", time_to_go=True,
                               speaking=True, speech_age=True, feedback=False)
    hold = rollout.Policy(init=lambda k, o, h: jnp.zeros((), jnp.int32),
                          act=lambda t, o, h, k: (jnp.asarray(episodes.fac[:, 0]), t + 1))
    traj, _ = rollout.make_rollout(ENV, lambda _: hold, 2, batch_policy=True)(
        None, params, jax.random.key(0))
    seen = np.asarray(traj["history"]).reshape(-1, 58)
    np.testing.assert_allclose(seen[:, [28, 57]], pairs["observation"][:, [28, 57]], atol=1e-6)
    frame = episode_observations(episodes, SHIFT.layout)
    assert frame.shape == (4, 50, 29)
    # With `start_velocity`, the open-loop velocity field is the episode's first frame's.
    moving = dataclasses.replace(SHIFT, start_velocity=True)
    pairs, _ = gd.training_data(moving, episodes)
    params = params.replace(start_velocity=True)
    traj, _ = rollout.make_rollout(ENV, lambda _: hold, 2, batch_policy=True)(
        None, params, jax.random.key(0))
    seen = np.asarray(traj["history"]).reshape(4, 49, 58)
    np.testing.assert_allclose(seen[..., 31:33], pairs["observation"].reshape(4, 49, 58)[
        ..., 31:33], atol=1e-5)
    np.testing.assert_allclose(seen[..., 31:33], np.repeat(episodes.vel[:, :1], 49, 1),
                               atol=1e-5)
    with pytest.raises(UserError, match="open-loop cue"):
        gd.GazeDesign(start_velocity=True)


class PlanAgent:
    """A stand-in agent whose plan is fixed absolute onsets (frames) and a landing offset from
    the goal (rad), read back relative to the frame it acts on (from the time-to-go cue)."""

    config = SimpleNamespace(inference=None)

    def __init__(self, design, t1, offset=(0.0, 0.0), t2=shifts.NONE_ONSET, relative=None):
        self.design, self.t1, self.offset, self.t2, self.relative = design, t1, offset, t2, relative

    def act(self, state, hist, key):
        k = jnp.round(49.0 * (1.0 - self.design.layout.latest(hist, "time_to_go")))  # [E, 1]
        if self.relative is not None:  # always `relative` frames from now
            plan = jnp.concatenate([jnp.full_like(k, self.relative),
                                    jnp.broadcast_to(jnp.asarray(self.offset), k.shape[:1] + (2,)),
                                    jnp.full_like(k, shifts.NONE_ONSET)], -1)
        else:
            plan = jnp.concatenate([self.t1 - k, jnp.broadcast_to(jnp.asarray(self.offset),
                                                                  k.shape[:1] + (2,)),
                                    self.t2 - k], -1)
        return shifts.encode(plan[:, :self.design.act_dim], self.design.asinh_scale, xp=jnp)


def hand_rollout(start, goal, plan, design, fps=FPS):
    """The shift policy by hand, one frame at a time (the docstring of `shift_policy`)."""
    t1, mid, t2 = plan
    timing = design.timing
    frames = lambda a: float(np.ceil(timing.frames(np.linalg.norm(a), fps)))
    x = [np.asarray(start, float)]
    pos, origin, landing, onset, dur, count = start, start, start, 0.0, 0.0, 0
    for k in range(49):
        if k >= onset + dur and count < 2 and np.linalg.norm(goal - pos) > AT_GOAL:
            deadline = k + frames(goal - pos) >= 49
            due = (t1 if count == 0 else t2) <= k
            if due or deadline:
                use_mid = (count == 0 and design.shifts == 2 and not deadline
                           and np.linalg.norm(mid - goal) > 0.05
                           and k + frames(mid - pos) + frames(goal - mid) <= 49)
                target = mid if use_mid else goal
                origin, landing, onset, dur = pos, target, float(k), frames(target - pos)
                count = 1 if use_mid else 2
        x.append(primitives.shift_position(origin, landing, onset, max(dur, 1.0), k + 1))
        pos = landing
    return np.stack(x)


@pytest.mark.parametrize("case", ["two", "one", "late", "none"])
def test_shift_policy_rollout_equals_a_hand_loop(episodes, case):
    """The jitted rollout (env at ω = 300, one `lax.scan`) follows the hand loop within the
    servo's residual, and lands on the goal."""
    d = SHIFT if case != "one" else dataclasses.replace(SHIFT, shifts=1)
    t1, off, t2 = {"two": (6, (0.3, -0.2), 24), "one": (12, (0, 0), 60),
                   "late": (40, (0.3, 0.1), 60), "none": (60, (0, 0), 60)}[case]
    agent = PlanAgent(d, t1, off, t2)
    pairs, env_actions = gd.training_data(d, episodes)
    params = GazeParams.create(episodes, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    pred, _ = make_rollouts(lambda s: design_policy(d, agent, s, FPS))(None, params,
                                                                      jax.random.key(0))
    pred = np.asarray(pred)
    for e in range(len(episodes)):
        start, goal = episodes.fac[e, 0], episodes.goal[e]
        want = hand_rollout(start, goal, (t1, goal + np.asarray(off), t2), d)
        np.testing.assert_allclose(pred[e], want, atol=2e-3)
        assert np.linalg.norm(pred[e, -1] - goal) < 2e-3
    if case == "two":  # two decisive shifts, the first launched at frame 6
        speed = np.linalg.norm(np.diff(pred[0], axis=0), axis=-1) * FPS
        assert speed[:6].max() < 1e-2 and speed[6] > 1e-2


def test_event_replanning_holds_a_plan_that_frame_replanning_postpones(episodes):
    """An agent that always answers 'in 5 frames': re-planned every frame, the shift never
    comes due and waits for the deadline; re-planned on events (here only the first frame and
    speaker changes), it is launched 5 frames after the last plan."""
    ep = episodes.take(np.arange(1))
    ep.speaking[:] = 0.0                                   # no speaker change: one plan
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    onsets = {}
    for replan in ("frame", "event"):
        d = dataclasses.replace(SHIFT, shifts=1, replan=replan)
        pred, _ = make_rollouts(lambda s, d=d: design_policy(d, PlanAgent(d, 0, relative=5.0),
                                                             s, FPS))(None, params,
                                                                      jax.random.key(0))
        speed = np.linalg.norm(np.diff(np.asarray(pred)[0], axis=0), axis=-1)
        onsets[replan] = int(np.argmax(speed > 1e-4))
    amp = np.linalg.norm(ep.goal[0] - ep.fac[0, 0])
    assert amp > 0.05
    assert onsets["event"] == 5
    assert onsets["frame"] == 49 - int(np.ceil(SHIFT.timing.frames(amp, FPS)))


def test_micro_motion_and_design_checks(episodes):
    d = dataclasses.replace(SHIFT, shifts=1, micro_motion=0.003)
    params = GazeParams.create(episodes, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    still = dataclasses.replace(d, micro_motion=0.0)
    run = lambda d: np.asarray(make_rollouts(lambda s: design_policy(
        d, PlanAgent(d, 20), s, FPS))(None, params, jax.random.key(3))[0])
    residual = run(d) - run(still)
    assert 0.0025 < residual[:, 1:].std() < 0.0035          # N(0, 0.003²) per frame and axis
    with pytest.raises(UserError, match="needs feedback=False"):
        gd.GazeDesign(action="shift")
    with pytest.raises(UserError, match="design.shifts must be 1 or 2"):
        dataclasses.replace(SHIFT, shifts=3)
    with pytest.raises(UserError, match="needs the episodes' frame rate"):
        design_policy(SHIFT, PlanAgent(SHIFT, 10), None)
    # The fields added with the shift action stay out of older designs' records.
    assert set(gd.PAPER_PROTOCOL.training_record()) == set(gd.TRAINING_FIELDS)
    assert set(gd.PAPER_PROTOCOL.execution_record()) == set(gd.EXECUTION_FIELDS)
    assert SHIFT.training_record()["shifts"] == 2
    assert dataclasses.replace(SHIFT, replan="event").training_record() == SHIFT.training_record()
    assert SHIFT.describe().startswith("decisive shifts: onsets of up to two shifts")
    # The fixation noise estimate of a white series of std 0.003 rad.
    noisy = 0.003 * np.random.default_rng(0).standard_normal((200, 50, 2))
    np.testing.assert_allclose(shifts.fixation_noise(noisy, FPS), 0.003, rtol=0.1)


def test_the_decisive_design_resolves():
    from experiments.configs import gaze_designs

    d = gaze_designs.get("decisive")
    assert d.gaze == gd.GazeDesign(action="shift", shifts=2, asinh_scale=0.02, time_to_go=True,
                                   speaking=True, speech_age=True, start_velocity=True,
                                   feedback=False, replan="frame", micro_motion=0.003,
                                   continue_start=True, end_in_flight=True)
    assert d.ibc["inference.average"] == 16 and d.ibc["ibc.num_counter_examples"] == 16
    assert gaze_designs.get("decisive-execution-shift_event").gaze.replan == "event"
    # The execution measured before (docs/gaze_study.md §D2–D3): from rest, landing at rest.
    before = gaze_designs.get("decisive-execution-shift_frame").gaze
    assert not (before.continue_start or before.end_in_flight)
    assert before.training_record() == d.gaze.training_record()


def test_a_shift_under_way_at_the_start_is_continued(episodes):
    """`continue_start`: episodes whose head moves at 4 rad/s towards the goal at frame 0 keep
    that velocity on the first frame (from rest: almost still) and land on the goal at rest;
    a shift due later than `CONTINUE_WITHIN`, or a start velocity away from the goal, starts
    from rest as without the option."""
    from ibc_jax.tasks.gaze.policy import CONTINUE_WITHIN

    ep = episodes.take(np.arange(4))
    ep.fac[:, -1] = ep.fac[:, 0] + np.array([[0.6, 0.1], [-0.5, 0.2], [0.4, -0.3], [-0.7, 0.0]])
    direction = ep.goal - ep.fac[:, 0]
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    ep.vel[:, 0] = 4.0 * direction * np.array([[1], [1], [1], [-1]])  # the last one away
    base = dataclasses.replace(SHIFT, shifts=1, start_velocity=True)
    cont = dataclasses.replace(base, continue_start=True)
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False,
                               start_velocity=True)

    def run(d, t1):
        return np.asarray(make_rollouts(lambda s: design_policy(d, PlanAgent(d, t1), s, FPS))(
            None, params, jax.random.key(0))[0])

    moved = run(cont, 0.0)
    step = np.linalg.norm(moved[:, 1] - moved[:, 0], axis=-1) * FPS     # rad/s on frame 1
    np.testing.assert_allclose(step[:3], 4.0, rtol=0.15)
    rest = run(base, 0.0)
    assert np.all(np.linalg.norm(rest[:, 1] - rest[:, 0], axis=-1) * FPS < 0.3)
    assert step[3] < 0.3                                                # away: from rest
    np.testing.assert_allclose(moved[:, -1], ep.goal, atol=2e-3)
    speed = np.linalg.norm(np.diff(moved, axis=1), axis=-1) * FPS
    assert np.all(speed[:3, -5:] < 1e-2)                                # landed, at rest
    # Continued shifts are shorter than from rest (they began before the episode).
    assert np.all(np.argmax(speed[:3] < 1e-2, 1) < np.argmax(
        np.linalg.norm(np.diff(rest, axis=1), axis=-1)[:3] * FPS < 1e-2, 1))
    late = run(cont, CONTINUE_WITHIN + 3)
    np.testing.assert_allclose(late, run(base, CONTINUE_WITHIN + 3), atol=1e-6)
    with pytest.raises(UserError, match="continue_start"):
        dataclasses.replace(SHIFT, continue_start=True)               # no start-velocity cue
    assert cont.training_record() == base.training_record()
    assert cont.execution_record()["continue_start"] is True
    assert "continued" in cont.describe()


@pytest.mark.parametrize("t1, onset", [(42.0, 42), (46.0, 43), (60.0, 38)])
def test_a_late_last_shift_passes_the_goal_in_flight(episodes, t1, onset):
    """`end_in_flight`, a 0.5 rad shift (D = 11 frames, from-rest deadline frame 38): planned at
    42 it starts at 42 and passes the goal on frame 49 at phase 7/11; planned at 46 it is held
    only until frame 43 (phase 6/11 ≥ `IN_FLIGHT_PHASE` · D + 1 frame); not planned in the
    episode (60) it starts at the deadline and lands at rest, as without the option."""
    from ibc_jax.tasks.gaze.policy import IN_FLIGHT_PHASE

    ep = episodes.take(np.arange(2))
    ep.fac[:, -1] = ep.fac[:, 0] + np.array([[0.5, 0.0], [0.0, -0.5]])
    d = dataclasses.replace(SHIFT, shifts=1, end_in_flight=True)
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    run = lambda d: np.asarray(make_rollouts(lambda s: design_policy(d, PlanAgent(d, t1), s, FPS))(
        None, params, jax.random.key(0))[0])
    pred = run(d)
    dur = float(np.ceil(d.timing.frames(0.5, FPS)))
    assert dur == 11.0 and (t1 > 49 or 49 - onset >= IN_FLIGHT_PHASE * dur)
    phase = (49 - onset) / dur
    k = np.arange(50)
    for e in range(2):
        start, goal = ep.fac[e, 0], ep.goal[e]
        landing = primitives.in_flight_landing(start, goal, phase)
        want = primitives.shift_position(start, landing, float(onset), dur, k)
        np.testing.assert_allclose(pred[e], want, atol=2e-3)
        np.testing.assert_allclose(pred[e, -1], goal, atol=2e-3)   # the goal on frame 49
    speed = np.linalg.norm(np.diff(pred, axis=1), axis=-1) * FPS
    assert np.all(speed[:, :onset - 1] < 1e-2) and np.all(speed[:, onset] > 1e-2)
    if t1 < 49:   # in flight on the last frame; without the option launched at 38, at rest
        assert np.all(speed[:, -1] > 1.0)
        still = run(dataclasses.replace(d, end_in_flight=False))
        s2 = np.linalg.norm(np.diff(still, axis=1), axis=-1) * FPS
        # From rest at 38: the last frame is the min-jerk's tail, 0.5 · 10 / 11³ · 30 ≈ 0.11 rad/s.
        assert np.all(s2[:, 38] > 1e-2) and np.all(s2[:, -1] < 0.2)
    else:
        assert np.all(speed[:, -1] < 0.2)
    with pytest.raises(UserError, match="end_in_flight"):
        gd.GazeDesign(end_in_flight=True)


def test_the_landing_of_the_mode_not_of_the_mean(episodes):
    """Samples landing on two faces either side of the goal: their mean is the goal (one shift),
    the mode's landing (`landing_mode_radius`) is the best sample's face (two shifts)."""
    from ibc_jax.tasks.gaze.policy import mode_landing

    land = jnp.asarray([[[0.0, 0.0], [0.5, 0.0], [0.05, 0.0], [-0.5, 0.0]]])
    w = jnp.full((1, 4), 0.25)
    np.testing.assert_allclose(mode_landing(land, w, 0.15), [[0.025, 0.0]], atol=1e-7)
    np.testing.assert_allclose(mode_landing(land, w, 10.0), [[0.0125, 0.0]], atol=1e-7)

    class SampleAgent:  # the four best plans, best first: L1 on the goal ± 0.4 rad in pitch,
        config = SimpleNamespace(inference=SimpleNamespace(average=4))  # T1 = 10, T2 = 30

        def best_actions(self, state, hist, key):
            k = jnp.round(49.0 * (1.0 - SHIFT.layout.latest(hist, "time_to_go")))[:, :1]
            off = jnp.asarray([[0.0, 0.4], [0.0, -0.4], [0.0, 0.41], [0.0, -0.41]])
            e = k.shape[0]
            plans = jnp.concatenate([jnp.broadcast_to(10.0 - k[:, None], (e, 4, 1)),
                                     jnp.broadcast_to(off, (e, 4, 2)),
                                     jnp.broadcast_to(30.0 - k[:, None], (e, 4, 1))], -1)
            return shifts.encode(plans, 0.02, xp=jnp), jnp.full((e, 4), 0.25)

    ep = episodes.take(np.arange(1))
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    counts = {}
    for r in (0.0, 0.15):
        d = dataclasses.replace(SHIFT, landing_mode_radius=r)
        pred = np.asarray(make_rollouts(lambda s, d=d: design_policy(d, SampleAgent(), s, FPS))(
            None, params, jax.random.key(0))[0])[0]
        counts[r] = len(primitives.shift_extents(pred, FPS)[0])
        if r:   # the first shift lands on the best sample's face, 0.405 rad from the goal
            np.testing.assert_allclose(pred[25], ep.goal[0] + [0.0, 0.405], atol=2e-3)
    assert counts == {0.0: 1, 0.15: 2}
    with pytest.raises(UserError, match="landing_mode_radius"):
        dataclasses.replace(SHIFT, landing_mode_radius=-1.0)


def test_a_two_shift_plan_fits_when_its_second_shift_may_end_in_flight(episodes):
    """Goal 0.5 rad from the start, L1 0.3 rad beyond it (12 + 10 frames from rest): launched at
    30 the two shifts need until frame 52 at rest, so without `end_in_flight` the plan is one
    shift; ending in flight the first lands on L1 at 42 and the second, planned at 44, passes
    the goal on frame 49 at half its duration."""
    ep = episodes.take(np.arange(1))
    ep.fac[:, -1] = ep.fac[:, 0] + np.array([[-0.5, 0.0]])
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    pred = {}
    for fly in (False, True):
        d = dataclasses.replace(SHIFT, end_in_flight=fly)
        agent = PlanAgent(d, 30.0, offset=(0.0, 0.3), t2=44.0)
        pred[fly] = np.asarray(make_rollouts(lambda s, d=d, a=agent: design_policy(d, a, s, FPS))(
            None, params, jax.random.key(0))[0])[0]
        np.testing.assert_allclose(pred[fly][-1], ep.goal[0], atol=2e-3)
    assert len(primitives.shift_extents(pred[False], FPS)[0]) == 1
    assert len(primitives.shift_extents(pred[True], FPS)[0]) == 2
    np.testing.assert_allclose(pred[True][42:45], np.broadcast_to(ep.goal[0] + [0.0, 0.3],
                                                                  (3, 2)), atol=2e-3)
    assert np.linalg.norm(pred[True][-1] - pred[True][-2]) * FPS > 1.0


def test_the_samples_vote_on_one_shift_or_two():
    from ibc_jax.tasks.gaze.policy import SNAP, vote_plan

    # Samples (Δ1, L1 − goal, Δ2): two far landings with onsets 5 / 25, two near the goal with
    # one shift at 15 (Δ2 = 60, none).
    s = jnp.asarray([[[5.0, 0.4, 0.0, 25.0], [7.0, 0.3, 0.0, 27.0],
                      [15.0, 0.01, 0.0, 60.0], [17.0, -0.01, 0.0, 60.0]]])
    plain = jnp.asarray([[0.4, 0.3, 0.2, 0.1]])
    np.testing.assert_allclose(vote_plan(s, plain, 0.5), [[(2 + 2.1) / 0.7, 0.25 / 0.7, 0.0,
                                                           (10 + 8.1) / 0.7]], rtol=1e-6)
    # The far samples carry 0.7 of the weight: below a share of 0.8 the plan is the near pair's.
    near = vote_plan(s, plain, 0.8)
    np.testing.assert_allclose(near, [[(3.0 + 1.7) / 0.3, 0.001 / 0.3, 0.0, 60.0]], rtol=1e-5)
    assert float(jnp.linalg.norm(near[0, 1:3])) < SNAP
    # The plain mean would average the onsets of both kinds of plan.
    mean = jnp.sum(plain[..., None] * s, -2)
    assert float(mean[0, 0]) > 8.0 and float(vote_plan(s, plain, 0.5)[0, 0]) < 6.0
    with pytest.raises(UserError, match="landing_vote"):
        dataclasses.replace(SHIFT, landing_vote=1.5)
    with pytest.raises(UserError, match="set one of them"):
        dataclasses.replace(SHIFT, landing_vote=0.5, landing_mode_radius=0.15)
    # Only the `best` first of the winning kind; a share per episode.
    np.testing.assert_allclose(vote_plan(s, plain, 0.5, best=1)[0], s[0, 0], rtol=1e-6)
    both = vote_plan(jnp.concatenate([s, s]), jnp.concatenate([plain, plain]),
                     jnp.asarray([0.5, 0.8]))
    np.testing.assert_allclose(both, jnp.concatenate([vote_plan(s, plain, 0.5), near]),
                               rtol=1e-5)


class VoteAgent:
    """Four samples seen from frame k, best first: one plans two shifts (T1 = 10 to 0.4 rad
    above the goal, T2 = 30), three one shift to the goal at T1 = 20."""

    config = SimpleNamespace(inference=SimpleNamespace(average=4))

    def best_actions(self, state, hist, key):
        k = jnp.round(49.0 * (1.0 - SHIFT.layout.latest(hist, "time_to_go")))[:, :1]
        e = k.shape[0]
        plans = jnp.asarray([[10.0, 0.0, 0.4, 30.0]] + [[20.0, 0.0, 0.0, 60.0]] * 3)
        plans = jnp.broadcast_to(plans, (e, 4, 4)) - jnp.concatenate(
            [k, jnp.zeros((e, 2)), k], -1)[:, None]
        return shifts.encode(plans, 0.02, xp=jnp), jnp.full((e, 4), 0.25)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_sampled_vote_makes_two_shifts_as_often_as_the_samples_say(episodes, seed):
    """A quarter of the weight votes for two shifts: with a share drawn per episode about a
    quarter of 400 rollouts make two (binomial sd 0.022), a fixed vote at 0.5 never does."""
    ep = episodes.take(np.zeros(400, int))
    ep.fac[:, -1] = ep.fac[:, 0] + np.array([[-0.5, 0.0]])
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    share = {}
    for name, d in (("sampled", dataclasses.replace(SHIFT, sampled_vote=4)),
                    ("fixed", dataclasses.replace(SHIFT, landing_vote=0.5))):
        pred = np.asarray(make_rollouts(lambda s, d=d: design_policy(d, VoteAgent(), s, FPS))(
            None, params, jax.random.key(seed))[0])
        np.testing.assert_allclose(pred[:, -1], ep.goal, atol=2e-3)
        two = np.abs(pred[:, 25, 1] - (ep.goal[:, 1] + 0.4)) < 5e-3   # on L1 between the shifts
        one = np.abs(pred[:, 15] - ep.fac[:, 0]).max(-1) < 0.02        # still at the start
        assert np.all(two | one)
        share[name] = two.mean()
    assert abs(share["sampled"] - 0.25) < 0.07 and share["fixed"] == 0.0
    with pytest.raises(UserError, match="sampled_vote"):
        dataclasses.replace(SHIFT, sampled_vote=-1)
    with pytest.raises(UserError, match="replaces"):
        dataclasses.replace(SHIFT, sampled_vote=4, landing_vote=0.5)


class FlickerAgent:
    """Four samples seen from frame k, best first: on even frames two of them plan two shifts
    (T1 = 10 to 0.4 rad above the goal, T2 = 30) and two one shift to the goal at T1 = 20; on odd
    frames all four plan the one shift. The vote for two shifts flickers 0.5, 0, 0.5, …"""

    config = SimpleNamespace(inference=SimpleNamespace(average=4))

    def best_actions(self, state, hist, key):
        k = jnp.round(49.0 * (1.0 - SHIFT.layout.latest(hist, "time_to_go")))[:, :1]
        e = k.shape[0]
        two, one = jnp.asarray([10.0, 0.0, 0.4, 30.0]), jnp.asarray([20.0, 0.0, 0.0, 60.0])
        even = (jnp.mod(k, 2.0) == 0.0)[:, :, None]                                # [E, 1, 1]
        plans = jnp.where(even, jnp.stack([two, two, one, one]), jnp.stack([one] * 4))
        plans = plans - jnp.concatenate([k, jnp.zeros((e, 2)), k], -1)[:, None]
        return shifts.encode(plans, 0.02, xp=jnp), jnp.full((e, 4), 0.25)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_pooled_vote_counts_every_frame_so_far(episodes, seed):
    """A vote for two shifts that flickers between 0.5 and 0 from frame to frame: re-planned
    every frame, the frame's own vote makes two shifts whenever the share drawn is ≤ 0.5 (the
    two-shift plan is due on frame 10, an even frame), in about half of 400 rollouts; pooled,
    the vote on frame 10 is 6 × 0.5 / 11 = 0.27 and falls after it, so about 0.27 of them do
    (binomial sd 0.025)."""
    ep = episodes.take(np.zeros(400, int))
    ep.fac[:, -1] = ep.fac[:, 0] + np.array([[-0.5, 0.0]])
    params = GazeParams.create(ep, np.array([[-1.5, -1.5], [1.5, 1.5]]), action_kind="setpoint",
                               time_to_go=True, speaking=True, speech_age=True, feedback=False)
    share = {}
    for pool in (False, True):
        d = dataclasses.replace(SHIFT, sampled_vote=4, vote_pool=pool)
        pred = np.asarray(make_rollouts(lambda s, d=d: design_policy(d, FlickerAgent(), s, FPS))(
            None, params, jax.random.key(seed))[0])
        np.testing.assert_allclose(pred[:, -1], ep.goal, atol=2e-3)
        two = np.abs(pred[:, 25, 1] - (ep.goal[:, 1] + 0.4)) < 5e-3
        one = np.abs(pred[:, 15] - ep.fac[:, 0]).max(-1) < 0.02
        assert np.all(two | one)
        share[pool] = two.mean()
    assert abs(share[False] - 0.5) < 0.08 and abs(share[True] - 6 * 0.5 / 11) < 0.07
    with pytest.raises(UserError, match="vote_pool"):
        dataclasses.replace(SHIFT, vote_pool=True)


def test_the_medoid_plan_is_the_sample_nearest_the_mean_path():
    """Three one-shift plans to a goal 0.5 rad away launched at frames 10, 20 and 30 with equal
    weights: the mean path is centred on the middle one, which is picked whole; with the weight
    moved onto the late ones the late one is; a two-shift plan (by way of a landing 0.4 rad off
    the goal) far from the others is never the centre (all checked against paths made here)."""
    from ibc_jax.tasks.gaze.policy import medoid_plan

    frames = lambda a: jnp.ceil((0.25 + 0.22 * a) * FPS)
    one = lambda t1: [t1, 0.0, 0.0, 60.0]
    samples = jnp.asarray([[one(10.0), one(20.0), one(30.0), [5.0, 0.0, 0.4, 40.0]]])
    pos, goal = jnp.zeros((1, 2)), jnp.asarray([[0.5, 0.0]])
    even = jnp.asarray([[0.3, 0.4, 0.3, 0.0]])
    np.testing.assert_array_equal(medoid_plan(samples, even, pos, goal, 0.0, frames),
                                  samples[:, 1])
    late = jnp.asarray([[0.0, 0.1, 0.8, 0.1]])
    np.testing.assert_array_equal(medoid_plan(samples, late, pos, goal, 0.0, frames),
                                  samples[:, 2])
    # By hand: every path on frames 1..49 and its distance to the mean, the least picked.
    t = np.arange(50)
    d = np.ceil((0.25 + 0.22 * 0.5) * FPS)
    paths = [0.5 * primitives.min_jerk((t - t1) / d) for t1 in (10, 20, 30)]
    mean = 0.3 * paths[0] + 0.4 * paths[1] + 0.3 * paths[2]
    assert np.argmin([np.sum((p - mean)[1:] ** 2) for p in paths]) == 1
    with pytest.raises(UserError, match="medoid"):
        dataclasses.replace(SHIFT, medoid=True, sampled_vote=4)


def test_the_mode_landing_around_a_centre_averages_the_landings_near_it():
    from ibc_jax.tasks.gaze.policy import mode_landing

    landings = jnp.asarray([[[0.0, 0.0], [0.5, 0.0], [0.6, 0.1], [0.55, -0.1]]])
    w = jnp.full((1, 4), 0.25)
    np.testing.assert_allclose(mode_landing(landings, w, 0.15, jnp.asarray([[0.55, 0.0]])),
                               [[0.55, 0.0]], atol=1e-6)                  # the three near it
    np.testing.assert_allclose(mode_landing(landings, w, 0.15), [[0.0, 0.0]], atol=1e-6)


class FlickerOnsetAgent:
    """One shift to the goal whose absolute onset flickers with the frame: T1 = 10 on even
    frames, 30 on odd ones (a noisy estimate of the same onset)."""

    config = SimpleNamespace(inference=None)

    def __init__(self, design):
        self.design = design

    def act(self, state, hist, key):
        k = jnp.round(49.0 * (1.0 - self.design.layout.latest(hist, "time_to_go")))  # [E, 1]
        t1 = jnp.where(k % 2 == 0, 10.0, 30.0)
        return shifts.encode(t1 - k, self.design.asinh_scale, xp=jnp)


def hand_memory_launch(mu: float) -> int:
    """The launch frame of `FlickerOnsetAgent` with the carried onset μ · carried + (1 − μ) ·
    new (the first frame's as it is): the first k at which it is due."""
    carried = None
    for k in range(49):
        new = 10.0 if k % 2 == 0 else 30.0
        carried = new if carried is None else mu * carried + (1 - mu) * new
        if carried <= k:
            return k
    raise AssertionError("never due")


@pytest.mark.parametrize("mu", [0.0, 0.5, 0.8])
def test_onset_memory_averages_the_frames_onsets_before_launch(episodes, mu):
    """Without memory the flickering plan launches the first time a frame says 'now' (frame
    10); with memory μ the carried onset is the exponential average of the frames' (hand
    loop: frames 18 and 20 for μ = 0.5 and 0.8), between the two estimates; the rollout equals
    the hand loop with that onset."""
    d = dataclasses.replace(SHIFT, shifts=1, onset_memory=mu)
    params = GazeParams.create(episodes, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    pred, _ = make_rollouts(lambda s: design_policy(d, FlickerOnsetAgent(d), s, FPS))(
        None, params, jax.random.key(0))
    launch = hand_memory_launch(mu)
    assert launch == {0.0: 10, 0.5: 18, 0.8: 20}[mu]
    for e in range(len(episodes)):
        start, goal = episodes.fac[e, 0], episodes.goal[e]
        want = hand_rollout(start, goal, (launch, goal, shifts.NONE_ONSET), d)
        np.testing.assert_allclose(np.asarray(pred)[e], want, atol=2e-3)


def test_onset_memory_is_a_share_of_frame_replans():
    with pytest.raises(UserError, match="onset_memory must be a share"):
        dataclasses.replace(SHIFT, onset_memory=1.0)
    with pytest.raises(UserError, match="replan='frame'"):
        dataclasses.replace(SHIFT, onset_memory=0.5, replan="event")
    d = dataclasses.replace(SHIFT, onset_memory=0.8)
    assert d.execution_record()["onset_memory"] == 0.8 and "memory 0.8" in d.describe()
    assert "onset_memory" not in SHIFT.execution_record()      # old records keep their hash


def test_the_faces_cue_by_hand_and_in_the_env(episodes):
    """Each face from the goal, then from the start, zero where the face is not seen; the env
    shows the training pairs' cue on every frame; old designs' records are unchanged."""
    assert episodes.faces is not None
    d = dataclasses.replace(SHIFT, start_velocity=True, faces=True)
    assert d.layout.dim == SHIFT.layout.dim + 20 and d.training_record()["faces"] is True
    assert "faces" not in SHIFT.training_record() and "faces" in d.describe()
    ep = episodes.take(np.arange(4))
    ep.valid = np.ones((4, 50, 5))
    ep.valid[0, 10:, 2] = 0.0                             # participant 2 unseen from frame 10
    obs = episode_observations(ep, d.layout)              # [4, 50, dim]
    got = d.layout.get(obs, "faces")
    want_goal = (ep.faces - ep.goal[:, None, None]) * ep.frame_mask[..., None]
    want_start = (ep.faces - ep.fac[:, :1, None]) * ep.frame_mask[..., None]
    np.testing.assert_allclose(got[..., :10], want_goal.reshape(4, 50, 10), atol=1e-6)
    np.testing.assert_allclose(got[..., 10:], want_start.reshape(4, 50, 10), atol=1e-6)
    assert np.all(got[0, 10:, [4, 5, 14, 15]] == 0.0) and np.any(got[0, :10, 4] != 0.0)
    pairs, env_actions = gd.training_data(d, ep)
    params = GazeParams.create(ep, env_actions, action_kind="setpoint", time_to_go=True,
                               speaking=True, speech_age=True, start_velocity=True, faces=True,
                               feedback=False)
    hold = rollout.Policy(init=lambda k, o, h: jnp.zeros((), jnp.int32),
                          act=lambda t, o, h, k: (jnp.asarray(ep.fac[:, 0]), t + 1))
    traj, _ = rollout.make_rollout(ENV, lambda _: hold, 2, batch_policy=True)(
        None, params, jax.random.key(0))
    dim = d.layout.dim
    seen = np.asarray(traj["history"]).reshape(4, 49, 2 * dim)[..., dim:]
    np.testing.assert_allclose(d.layout.get(seen, "faces"),
                               d.layout.get(pairs["observation"].reshape(4, 49, 2 * dim)[..., dim:],
                                            "faces"), atol=1e-5)
    no_faces = dataclasses.replace(ep, faces=None)
    with pytest.raises(UserError, match="faces cue"):
        episode_observations(no_faces, d.layout)
    with pytest.raises(UserError, match="faces cue"):
        GazeParams.create(no_faces, env_actions, faces=True)
