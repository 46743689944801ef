"""The crossing-frame energy (`ibc_jax.tasks.gaze.onset`) and the policy it times
(`design.onset_threshold` in `policy.shift_policy`)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import design as gd
from ibc_jax.tasks.gaze import onset, primitives
from ibc_jax.tasks.gaze.env import GazeParams, make_rollouts
from ibc_jax.tasks.gaze.policy import design_policy
from tests.gaze.test_shifts import FPS, SHIFT, PlanAgent, episodes, hand_rollout  # noqa: F401

TIMED = dataclasses.replace(SHIFT, onset_threshold=0.5)


def test_info_nce_is_the_cross_entropy_over_every_frame():
    rng = np.random.default_rng(0)
    energy = rng.normal(size=(7, onset.NUM_CLASSES))
    labels = rng.integers(0, onset.NUM_CLASSES, 7)
    weights = rng.uniform(0.5, 2.0, 7)
    # −log(exp(−E*) / Σ_j exp(−E_j)), by hand in float64.
    nll = energy[np.arange(7), labels] + np.log(np.sum(np.exp(-energy), axis=1))
    want = np.mean(weights * nll)
    got = float(onset.info_nce(jnp.asarray(energy), jnp.asarray(labels), jnp.asarray(weights)))
    assert got == pytest.approx(want, rel=1e-5)


def test_crossing_classes_of_hand_made_episodes():
    k = np.arange(50)
    fac = np.zeros((3, 50, 2))
    fac[0, :, 0] = 0.4 * primitives.min_jerk((k - 10) / 9)   # half-way at 10 + 4.5 frames
    fac[1, :, 1] = -0.3 * primitives.min_jerk((k - 30) / 9)  # ... at 34.5
    goal = fac[:, -1].copy()
    goal[2] = [0.2, 0.0]                                     # never moves towards it
    np.testing.assert_array_equal(onset.crossing_classes(fac, goal), [15, 35, 50])


def test_launch_due_against_the_cumulative_sum_by_hand():
    rng = np.random.default_rng(1)
    p = rng.dirichlet(np.ones(onset.NUM_CLASSES), size=5)
    half = np.array([3.0, 4.5, 5.5, 0.0, 40.0])
    for k in (0, 7, 30):
        got = np.asarray(onset.launch_due(jnp.log(jnp.asarray(p, jnp.float32)), k,
                                          jnp.asarray(half), 0.5))
        c = np.minimum(k + np.round(half), onset.NUM_CLASSES - 1).astype(int)
        want = np.array([p[e, :c[e] + 1].sum() >= 0.5 for e in range(5)])
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(
        onset.launch_due(np.log(p), 0, half, 0.5, xp=np),
        np.asarray(onset.launch_due(jnp.log(jnp.asarray(p)), 0, jnp.asarray(half), 0.5)))


@pytest.mark.parametrize("seed", [0, 1])
def test_fit_learns_a_rule_and_ignores_unweighted_pairs(seed):
    """C = 5 · (the index of the largest of 8 features): learnable exactly. Pairs of weight 0
    (a goal at the start) carry wrong labels and must not move what is learned."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(4000, 8)).astype(np.float32)
    labels = 5 * np.argmax(x, axis=1)
    wrong = rng.uniform(size=4000) < 0.3
    weights = np.where(wrong, 0.0, 1.0)
    train_labels = np.where(wrong, onset.NUM_CLASSES - 1, labels)
    model, losses = onset.fit(x, train_labels, weights, jax.random.key(seed), steps=600,
                              batch=256, width=64)
    assert losses[-50:].mean() < 0.5 * losses[:50].mean()
    test = rng.normal(size=(1000, 8)).astype(np.float32)
    lp = np.asarray(onset.log_probs(model, test))
    np.testing.assert_allclose(np.exp(lp).sum(-1), 1.0, atol=1e-5)
    accuracy = np.mean(lp.argmax(-1) == 5 * np.argmax(test, axis=1))
    assert accuracy > 0.85
    assert np.mean(lp.argmax(-1) == onset.NUM_CLASSES - 1) < 0.02


def test_fit_refuses_bad_input_naming_it():
    x = np.zeros((4, 3), np.float32)
    with pytest.raises(UserError, match="labels must be crossing frames"):
        onset.fit(x, np.array([0, 1, 2, 51]), np.ones(4), jax.random.key(0), steps=1)
    with pytest.raises(UserError, match="not all 0"):
        onset.fit(x, np.zeros(4, int), np.zeros(4), jax.random.key(0), steps=1)
    with pytest.raises(UserError, match=r"must be \[N, D\]"):
        onset.fit(x, np.zeros(3, int), np.ones(4), jax.random.key(0), steps=1)


def test_training_pairs_are_the_agents_observations(episodes):  # noqa: F811
    obs, labels, weights = onset.training_pairs(TIMED, episodes)
    pairs, _ = gd.training_data(TIMED, episodes)
    np.testing.assert_array_equal(obs, pairs["observation"])
    np.testing.assert_array_equal(labels.reshape(4, 49),
                                  np.repeat(onset.crossing_classes(episodes.fac, episodes.goal)
                                            [:, None], 49, 1))
    d2 = np.sum((episodes.goal - episodes.fac[:, 0]) ** 2, -1)
    np.testing.assert_allclose(weights.reshape(4, 49)[:, 0], d2, rtol=1e-6)


def peaked(crossing: int, dim: int) -> onset.OnsetModel:
    """An onset model certain that the crossing is on frame `crossing`, whatever it sees."""
    params = onset.OnsetEnergy(8).init(jax.random.key(0), jnp.zeros((1, dim)))
    params = jax.tree_util.tree_map(jnp.zeros_like, params)
    bias = jnp.zeros(onset.NUM_CLASSES).at[crossing].set(60.0)
    params["params"]["Dense_2"]["bias"] = bias
    return onset.OnsetModel(params=params, mean=jnp.zeros(dim), std=jnp.ones(dim), width=8)


@pytest.mark.parametrize("case", ["one", "two"])
def test_the_first_shift_is_launched_when_the_energy_says(episodes, case):  # noqa: F811
    """Certain of a crossing on frame 24, the policy launches its first shift on the first
    frame k with k + round(D/2) ≥ 24, whatever the plan's T1 (6 or 40), and moves the plan's T2
    by as much: the hand loop with those onsets."""
    crossing = 24
    params = GazeParams.create(episodes, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    d = TIMED if case == "two" else dataclasses.replace(TIMED, shifts=1)
    model = peaked(crossing, 2 * d.layout.dim)
    for t1 in (6, 40):
        t2 = t1 + 14 if case == "two" else 60
        off = (0.3, -0.2) if case == "two" else (0.0, 0.0)
        agent = PlanAgent(d, t1, off, t2)
        pred = np.asarray(make_rollouts(lambda s, a=agent: design_policy(d, a, s[0], FPS, s[1]))(
            (None, model), params, jax.random.key(0))[0])
        for e in range(len(episodes)):
            start, goal = episodes.fac[e, 0], episodes.goal[e]
            dur = np.ceil(d.timing.frames(np.linalg.norm(goal - start), FPS))
            k1 = max(crossing - np.round(dur / 2), 0)
            plan = (k1, goal + np.asarray(off), t2 + (k1 - t1) if case == "two" else 60)
            np.testing.assert_allclose(pred[e], hand_rollout(start, goal, plan, d), atol=2e-3)
            speed = np.linalg.norm(np.diff(pred[e], axis=0), axis=-1) * FPS
            assert speed[:int(k1)].max() < 1e-2 and speed[int(k1)] > 1e-2


def test_onset_threshold_checks():
    with pytest.raises(UserError, match="needs action='shift'"):
        gd.GazeDesign(onset_threshold=0.5)
    with pytest.raises(UserError, match="must be a probability"):
        dataclasses.replace(SHIFT, onset_threshold=1.5)
    with pytest.raises(UserError, match="pass onset_model"):
        design_policy(TIMED, PlanAgent(TIMED, 10), None, FPS)
    assert TIMED.training_record() == SHIFT.training_record()      # the same checkpoints
    assert TIMED.execution_record()["onset_threshold"] == 0.5
    assert "onset_threshold" not in SHIFT.execution_record()
    assert "crossing-frame energy" in TIMED.describe()


def test_plan_crossing_offset_is_the_crossing_of_the_plans_own_path(episodes):  # noqa: F811
    """From the first onset (frame 0 here), the frame on which the hand loop's path — one shift,
    or two by way of L1 (ahead of half-way, short of it, or behind the start) — first covers
    half of start → goal (`metrics.crossing_frame`)."""
    from ibc_jax.tasks.gaze import metrics
    from ibc_jax.tasks.gaze.policy import plan_crossing_offset

    frames = lambda a: jnp.ceil(SHIFT.timing.frames(a, FPS, xp=jnp))
    start, goal = episodes.fac[:, 0], episodes.goal
    for share, gap in ((0.0, 60), (0.8, 12), (0.3, 10), (-0.4, 14), (1.3, 5)):
        mid = start + share * (goal - start) if share else goal
        got = np.asarray(plan_crossing_offset(jnp.asarray(start), jnp.asarray(goal),
                                              jnp.asarray(mid), jnp.full(len(goal), gap),
                                              frames))
        paths = np.stack([hand_rollout(start[e], goal[e], (0, mid[e], gap), SHIFT)
                          for e in range(len(goal))])
        # A minimum-jerk shift of an even number of frames is half-way exactly on its middle
        # frame, where float32 and float64 may round either side: there either frame is right.
        earliest = metrics.crossing_frame(paths, goal, fraction=0.5 - 1e-5)
        latest = metrics.crossing_frame(paths, goal, fraction=0.5 + 1e-5)
        # Where both are defined: a shift to time, and two of them where the plan says two.
        far = np.linalg.norm(goal - start, axis=-1) > 0.05
        if share:
            far &= np.linalg.norm(mid - goal, axis=-1) > 0.05
        assert far.sum() >= 2
        assert np.all(latest - earliest <= 1)                   # a tie spans one frame at most
        assert np.all((got[far] >= earliest[far]) & (got[far] <= latest[far])), (
            share, got[far], earliest[far], latest[far])


def test_a_shift_the_energy_calls_late_ends_in_flight(episodes):  # noqa: F811
    """Certain of a crossing on frame 49 and with a plan of no shift at all, the policy holds
    the shift past its from-rest deadline and passes the goal on frame 49 in flight
    (`end_in_flight`), as the human's head does; without `end_in_flight` it lands at rest."""
    from ibc_jax.tasks.gaze import metrics

    params = GazeParams.create(episodes, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    model = peaked(49, 2 * TIMED.layout.dim)
    far = np.linalg.norm(episodes.goal - episodes.fac[:, 0], axis=-1) > 0.1
    assert far.sum() >= 2
    speeds = {}
    for flight in (True, False):
        d = dataclasses.replace(TIMED, shifts=1, end_in_flight=flight)
        pred = np.asarray(make_rollouts(lambda s, d=d: design_policy(
            d, PlanAgent(d, 60), s[0], FPS, s[1]))((None, model), params,
                                                    jax.random.key(0))[0])
        np.testing.assert_allclose(pred[far, -1], episodes.goal[far], atol=2e-3)
        speeds[flight] = np.linalg.norm(pred[far, -1] - pred[far, -2], axis=-1) * FPS
    assert np.all(speeds[True] > metrics.SHIFT_SPEED) and np.all(speeds[False] < 0.5)


def test_onset_spread_draws_the_threshold_per_episode(episodes):  # noqa: F811
    """An energy that knows nothing (every frame as likely): θ = 0.5 launches every copy of an
    episode on the same frame, its median; θ drawn from U(0, 1) per episode (`onset_spread`
    0.5) launches them on frames spread over the episode, around that median."""
    copies = episodes.take(np.zeros(64, int))
    params = GazeParams.create(copies, np.array([[-1.5, -1.5], [1.5, 1.5]]),
                               action_kind="setpoint", time_to_go=True, speaking=True,
                               speech_age=True, feedback=False)
    flat = peaked(0, 2 * TIMED.layout.dim)
    flat = flat.replace(params=jax.tree_util.tree_map(jnp.zeros_like, flat.params))
    launches = {}
    for spread in (0.0, 0.5):
        d = dataclasses.replace(TIMED, shifts=1, onset_spread=spread)
        pred = np.asarray(make_rollouts(lambda s, d=d: design_policy(
            d, PlanAgent(d, 60), s[0], FPS, s[1]))((None, flat), params, jax.random.key(2))[0])
        speed = np.linalg.norm(np.diff(pred, axis=1), axis=-1) * FPS
        launches[spread] = np.argmax(speed > 1e-2, axis=1)
    assert np.ptp(launches[0.0]) == 0
    assert np.ptp(launches[0.5]) >= 20 and abs(np.median(launches[0.5]) - launches[0.0][0]) <= 4
    with pytest.raises(UserError, match="onset_spread must be in"):
        dataclasses.replace(TIMED, onset_spread=0.6)
