import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.windows import make_episodes
from ibc_jax import rollout
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.design import GazeDesign, training_data
from ibc_jax.tasks.gaze.env import ENV, GazeParams, make_rollouts, pd_frame, replay, reset, step
from ibc_jax.tasks.gaze.gym import GazeGymEnv
from ibc_jax.tasks.gaze.observation import ObservationLayout, episode_observations, stack_history

PAPER_LAYOUT = ObservationLayout()


def training_pairs(eps, time_to_go=False):
    """The paper design's training pairs (per-frame changes), optionally with time to go."""
    return training_data(GazeDesign(time_to_go=time_to_go), eps)[0]


@pytest.fixture(scope="module")
def episodes():
    table, _ = simulate_session(SimConfig(num_people=6, num_frames=1500), seed=5)
    eps, _ = make_episodes(table, stride=20)
    return eps


def test_pd_tracks_ground_truth(episodes):
    params = GazeParams.create(episodes, episodes.actions)
    pos = np.asarray(replay(params, episodes.actions))
    out = metrics.evaluate(pos, episodes.fac, episodes.goal, episodes.fps)
    assert out["r2_yaw"] > 0.9999 and out["r2_pitch"] > 0.9999
    assert out["asm"] == 1.0
    assert np.abs(pos - episodes.fac).max() < 0.01


def test_pd_settles_within_a_frame(episodes):
    params = GazeParams.create(episodes, episodes.actions)
    assert params.fps == 30.0
    pos, vel = pd_frame(params, jnp.zeros(2), jnp.zeros(2), jnp.array([0.1, -0.05]))
    # Critically damped, omega = 300 rad/s, 1/30 s: residual (1 + 10) e^-10 of the step.
    np.testing.assert_allclose(pos, [0.1, -0.05], rtol=2e-3)
    # Half the frame (60 fps): residual (1 + 5) e^-5 = 4 % of the step (the continuous PD law;
    # 50 Euler substeps land within 0.4 % of it), against 5e-4 in a 30-fps frame.
    half, _ = pd_frame(params.replace(fps=60.0), jnp.zeros(2), jnp.zeros(2), jnp.array([1.0, 1.0]))
    np.testing.assert_allclose(half, 1 - 6 * np.exp(-5), rtol=5e-3)


def test_action_is_clipped(episodes):
    params = GazeParams.create(episodes, np.array([[-0.01, -0.01], [0.01, 0.01]])).select(0)
    _, s0 = reset(jax.random.key(0), params)
    _, s1, _, _, info = step(jax.random.key(0), s0, jnp.array([1.0, -1.0]), params)
    np.testing.assert_allclose(s1.pos - s0.pos, [0.01, -0.01], rtol=2e-3)
    np.testing.assert_array_equal(info["pos"], s1.pos)


def test_params_refuse_episodes_of_another_frame_rate(episodes):
    import dataclasses

    params = GazeParams.create(episodes, episodes.actions)
    slower = dataclasses.replace(episodes, fps=15.0)
    with pytest.raises(UserError, match="15.0 fps, the environment runs at 30.0 fps"):
        params.with_episodes(slower)
    assert params.with_episodes(episodes.take(np.arange(2))).episode.goal.shape == (2, 2)


def test_scan_rollout_matches_gym_loop(episodes):
    params = GazeParams.create(episodes.take(np.arange(3)), training_pairs(episodes)["action"])

    def act(hist, key):  # toward the goal, reacting to a participant and the velocity
        del key
        cur, vel, goal = hist[..., 21:23], hist[..., 23:25], hist[..., 25:27]
        return 0.2 * (goal - cur) + 1e-3 * jnp.sin(50 * hist[..., 27:29]) + 1e-3 * vel

    policy = rollout.Policy(init=lambda key, obs, hist: 0,
                            act=lambda c, obs, hist, key: (act(hist, key), c))
    key = jax.random.key(0)
    pos, actions = make_rollouts(lambda _: policy)(None, params, key)
    env = GazeGymEnv(params)
    for e in range(3):
        obs, _ = env.reset(options={"episode": e})
        traj = [env._state.pos]
        for k in range(49):
            a = np.asarray(actions[e, k])
            # The same action the scan's policy computed from the same observation.
            expect = act(jnp.asarray(obs)[None], jax.random.fold_in(key, k))[0]
            np.testing.assert_allclose(a, expect, atol=1e-6)
            obs, _, done, _, info = env.step(a)
            traj.append(info["pos"])
        assert done
        np.testing.assert_allclose(np.stack(traj), pos[e], atol=1e-6)


def test_batch_policy_keys_and_history(episodes):
    """A batch policy acts with `fold_in(key, t)` and sees [obs[t-1], obs[t]], the first
    observation tiled; the trajectory records both."""
    params = GazeParams.create(episodes.take(np.arange(2)), episodes.actions)
    key = jax.random.key(7)
    policy = rollout.Policy(init=lambda k, obs, hist: 0,
                            act=lambda c, obs, hist, k: (jnp.zeros((2, 2)) + jax.random.uniform(
                                k, (1, 2), minval=-1e-3, maxval=1e-3), c))
    traj, _ = rollout.make_rollout(ENV, lambda _: policy, 2, batch_policy=True)(None, params, key)
    for t in (0, 5):
        expect = jax.random.uniform(jax.random.fold_in(key, t), (1, 2), minval=-1e-3, maxval=1e-3)
        np.testing.assert_array_equal(traj["action"][:, t], np.broadcast_to(expect, (2, 2)))
    hist, obs = np.asarray(traj["history"]), np.asarray(traj["observation"])
    assert hist.shape == (2, 49, 42) and obs.shape == (2, 49, 21)
    np.testing.assert_array_equal(hist[:, 0], np.concatenate([obs[:, 0], obs[:, 0]], -1))
    np.testing.assert_array_equal(hist[:, 7], np.concatenate([obs[:, 6], obs[:, 7]], -1))
    assert np.asarray(traj["done"])[:, -1].all() and not np.asarray(traj["done"])[:, :-1].any()


@pytest.mark.parametrize("time_to_go", [False, True])
def test_env_observations_match_training_data(episodes, time_to_go):
    """Fed the recorded actions, the env shows the policy what the training pairs contain."""
    ep = episodes.take(np.arange(1))
    pairs = training_pairs(ep, time_to_go)
    params = GazeParams.create(ep, ep.actions, time_to_go=time_to_go)
    env = GazeGymEnv(params)
    assert env.observation_space.shape == (pairs["observation"].shape[1],)
    obs, _ = env.reset(options={"episode": 0})
    seen = [obs]
    for k in range(48):
        obs, *_ = env.step(ep.actions[0, k])
        seen.append(obs)
    seen = np.stack(seen)
    assert seen.shape == pairs["observation"].shape
    lay = ObservationLayout(time_to_go=time_to_go)
    d = lay.dim
    vel = np.r_[lay.slice("velocity"), d + np.r_[lay.slice("velocity")]]
    other = np.setdiff1d(np.arange(2 * d), vel)
    if time_to_go:
        np.testing.assert_allclose(lay.latest(seen, "time_to_go")[[0, 1, 48], 0],
                                   [1.0, 48 / 49, 1 / 49], atol=1e-6)
    np.testing.assert_allclose(seen[:, other], pairs["observation"][:, other], atol=2e-3)
    np.testing.assert_allclose(seen[:, vel], pairs["observation"][:, vel], atol=0.1)


def test_env_observation_carries_the_per_frame_participant_mask():
    """A participant missing on some frames (lenient rule): at each frame t the env's
    observation zeroes and flags exactly the participants missing at t, equal to the
    training-pair observation of the same episode."""
    import dataclasses

    table, _ = simulate_session(SimConfig(num_people=6, num_frames=400), seed=7)
    valid, yaw, pitch = table.valid.copy(), table.yaw.copy(), table.pitch.copy()
    f = table.facilitator_person
    parts = [i for i in range(table.num_people) if i != f]
    cols = [parts[1], parts[3]]
    valid[:, cols] = True  # the simulator's own dropouts filled in on these two
    yaw[:, cols], pitch[:, cols] = np.nan_to_num(yaw[:, cols]), np.nan_to_num(pitch[:, cols])
    valid[110:130, parts[1]] = False   # slot 1 missing on frames 110..129 (beyond max_gap)
    valid[95:118, parts[3]] = False    # slot 3 on 95..117
    table = dataclasses.replace(table, valid=valid, yaw=yaw, pitch=pitch)
    eps, _ = make_episodes(table, stride=10, require_participants=False)
    ep = eps.take(np.flatnonzero(eps.start == 80))  # frames 80..129
    fm = ep.frame_mask[0]
    np.testing.assert_array_equal(fm[:, 1], (np.arange(80, 130) < 110).astype(float))
    np.testing.assert_array_equal(fm[:, 3], ~np.isin(np.arange(80, 130), np.arange(95, 118)))
    params = GazeParams.create(ep, ep.actions)
    assert params.episode.mask.shape == (1, 50, 5)
    # Step through the recorded actions with the pure reset / step (frame obs, 21 values).
    one = params.select(0)
    obs, state = jax.jit(reset)(jax.random.key(0), one)
    seen = [obs]
    step_j = jax.jit(step)
    for k in range(49):
        obs, state, *_ = step_j(jax.random.key(0), state, jnp.asarray(ep.actions[0, k]), one)
        seen.append(obs)
    seen = np.asarray(jnp.stack(seen))  # [50, 21]
    assert np.isfinite(seen).all()
    want = episode_observations(ep)[0]
    lay = PAPER_LAYOUT
    # The mask and the participants' gaze are those of frame t.
    np.testing.assert_array_equal(lay.get(seen, "mask"), fm)
    np.testing.assert_array_equal(lay.get(seen, "mask"), lay.get(want, "mask"))
    np.testing.assert_allclose(lay.get(seen, "participants"), lay.get(want, "participants"),
                               atol=1e-6)
    gone = lay.get(seen, "participants").reshape(50, 5, 2)[fm == 0]
    assert gone.size and (gone == 0).all()
    # And the policy's history input equals the training pairs' observation.
    pairs = training_pairs(ep)["observation"]
    hist = stack_history(seen[None])[0, :-1]
    for frame in (slice(0, lay.dim), slice(lay.dim, 2 * lay.dim)):
        for field in ("participants", "mask"):
            np.testing.assert_allclose(lay.get(hist[:, frame], field),
                                       lay.get(pairs[:, frame], field), atol=1e-6)
