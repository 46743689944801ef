"""Action representations, chunks in receding horizon, temporal ensembling and the setpoint env
(`ibc_jax.tasks.gaze.design`, `.policy`, `ibc_jax.rollout.chunk_policy`,
`ibc_jax.tasks.gaze.env`)."""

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
from ibc_jax.tasks.gaze.env import ENV, GazeParams, make_rollouts, replay, reset, step
from ibc_jax.tasks.gaze.observation import ObservationLayout
from ibc_jax.tasks.gaze.policy import design_policy

TTG = ObservationLayout(time_to_go=True)


@pytest.fixture(scope="module")
def episodes():
    table, _ = simulate_session(SimConfig(num_people=6, num_frames=1200), seed=11)
    eps, _ = make_episodes(table, stride=30)
    return eps.take(np.arange(4))


def test_chunk_targets_by_hand(episodes):
    fac = episodes.fac
    d = gd.GazeDesign(action="change", horizon=3, execute=2)
    t = gd.chunk_targets(d, episodes)
    assert t.shape == (4, 49, 3, 2)
    np.testing.assert_allclose(t[1, 10, 2], fac[1, 13] - fac[1, 12])
    np.testing.assert_allclose(t[1, 48], [fac[1, 49] - fac[1, 48], [0, 0], [0, 0]])
    s = gd.chunk_targets(gd.GazeDesign(action="setpoint", horizon=3, execute=3), episodes)
    np.testing.assert_allclose(s[2, 47], [fac[2, 48], fac[2, 49], fac[2, 49]])
    g = gd.chunk_targets(gd.GazeDesign(action="goal_offset", horizon=2), episodes)
    np.testing.assert_allclose(g[0, 5], fac[0, 6:8] - fac[0, 49])
    np.testing.assert_allclose(g[:, -1], 0.0, atol=1e-12)


@pytest.mark.parametrize("action", ["change", "setpoint", "goal_offset"])
def test_encode_decode_and_replay_reproduce_the_human(episodes, action):
    """The first step of every training chunk, decoded and fed to the env, replays the human."""
    d = gd.GazeDesign(action=action, horizon=4, execute=2, scale="asinh", asinh_scale=0.05)
    pairs, env_actions = gd.training_data(d, episodes)
    assert pairs["action"].shape == (4 * 49, 8) and env_actions.shape == (4 * 49 * 4, 2)
    goal = np.repeat(episodes.goal, 49, axis=0)
    dec = gd.decode(d, pairs["action"].astype(np.float64), goal)       # [N, H, 2]
    np.testing.assert_allclose(dec.reshape(-1, 2), env_actions, atol=1e-6)
    # asinh keeps small values: 1 mrad stays ~1 mrad, 1 rad shrinks to ~0.18.
    np.testing.assert_allclose(gd.scale(d, np.array([1e-3, 1.0])), [1e-3, 0.05 * np.arcsinh(20)],
                               rtol=1e-3)
    params = GazeParams.create(episodes, env_actions, action_kind=d.env_kind)
    first = dec[:, 0].reshape(4, 49, 2)
    pos = np.asarray(replay(params, first))
    assert np.abs(pos - episodes.fac).max() < 0.01


def test_setpoint_step_against_hand_computation(episodes):
    ep = episodes.take(np.arange(1))
    params = GazeParams.create(ep, np.array([[-1.0, -0.5], [1.0, 0.5]]),
                               action_kind="setpoint").select(0)
    _, s0 = reset(jax.random.key(0), params)
    s0 = s0.replace(vel=jnp.array([0.3, -0.2]))
    target = np.array([0.4, 0.9])                   # pitch beyond the data's 0.5: clipped
    _, s1, reward, _, info = step(jax.random.key(0), s0, jnp.asarray(target), params)
    # By hand: semi-implicit Euler, 50 substeps of 1 / (30 * 50) s, kp 9e4, kv 600.
    x, v = np.asarray(s0.pos, np.float64), np.array([0.3, -0.2])
    sp = np.array([0.4, 0.5])
    dt = 1 / 1500
    for _ in range(50):
        v = v + (9e4 * (sp - x) - 600 * v) * dt
        x = x + v * dt
    np.testing.assert_allclose(s1.pos, x, atol=1e-5)
    np.testing.assert_allclose(s1.vel, v, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(s1.obs_vel, (x - np.asarray(s0.pos)) * 30, atol=1e-3)
    np.testing.assert_allclose(-reward, np.linalg.norm(x - np.asarray(ep.goal[0])), atol=1e-5)
    assert np.abs(x - sp).max() < 2e-3          # a stiff servo: there within the frame
    # The same setpoint as a change from the current gaze lands at the same place.
    pc = GazeParams.create(ep, np.array([[-2.0, -2.0], [2.0, 2.0]])).select(0)
    _, s2, *_ = step(jax.random.key(0), s0, jnp.asarray(sp) - s0.pos, pc)
    np.testing.assert_allclose(s2.pos, s1.pos, atol=1e-6)


def _tagging_plan(horizon):
    """A plan whose j-th step reads `100 t_plan + j` (t_plan from the time-to-go cue)."""
    def plan(obs, hist, key):
        t_plan = jnp.round(49 * (1 - TTG.get(obs, "time_to_go")[..., 0]))   # [E]
        j = jnp.arange(horizon)
        tag = 100 * t_plan[:, None] + j[None]                             # [E, H]
        noise = 1e-3 * jax.random.uniform(key, (obs.shape[0], 1, 1))
        return jnp.stack([tag, -tag], -1) * 1e-6 + noise
    return plan


@pytest.mark.parametrize("horizon, execute, lead", [(8, 4, 0), (5, 2, 0), (3, 3, 0), (1, 1, 0),
                                                   (8, 4, 2), (5, 2, 3)])
def test_chunked_rollout_equals_hand_loop_and_executes_k_per_plan(episodes, horizon, execute,
                                                                  lead):
    params = GazeParams.create(episodes, np.array([[-1.0, -1.0], [1.0, 1.0]]), time_to_go=True)
    plan = _tagging_plan(horizon)
    policy = rollout.chunk_policy(plan, horizon, execute, lead=lead)
    key = jax.random.key(3)
    traj, _ = rollout.make_rollout(ENV, lambda _: policy, 2, batch_policy=True)(None, params, key)
    actions = np.asarray(traj["action"])                                  # [E, 49, 2]
    tag = np.round((actions[..., 0] - (actions[..., 0] + actions[..., 1]) / 2) * 1e6)
    t = np.arange(49)
    np.testing.assert_array_equal(tag // 100, np.broadcast_to(t - t % execute, tag.shape))
    np.testing.assert_array_equal(tag % 100, np.broadcast_to(t % execute + lead, tag.shape))
    # The hand-written loop: plan at t % k == 0 with the step's key, execute
    # plan[t - t_plan + lead].
    e = len(episodes)
    v_reset = jax.jit(jax.vmap(reset, in_axes=(0, params.batch_axes())))
    v_step = jax.jit(jax.vmap(step, in_axes=(0, 0, 0, params.batch_axes())))
    obs, state = v_reset(jax.random.split(key, e), params)
    hist = jnp.concatenate([obs, obs], -1)
    pos, calls = [np.asarray(state.pos)], 0
    for k in range(49):
        if k % execute == 0:
            current, t_plan = plan(obs, hist, jax.random.fold_in(key, k)), k
            calls += 1
        a = current[:, k - t_plan + lead]
        np.testing.assert_allclose(a, actions[:, k], atol=1e-7)
        nxt, state, *_ = v_step(jax.random.split(key, e), state, a, params)
        hist, obs = jnp.concatenate([obs, nxt], -1), nxt
        pos.append(np.asarray(state.pos))
    assert calls == -(-49 // execute)
    np.testing.assert_allclose(np.stack(pos, 1), rollout_positions(params, traj), atol=1e-6)


def rollout_positions(params, traj):
    return np.concatenate([np.asarray(params.episode.start)[:, None],
                           np.asarray(traj["info"]["pos"])], 1)


def test_temporal_ensembling_weights_by_hand(episodes):
    params = GazeParams.create(episodes, np.array([[-1.0, -1.0], [1.0, 1.0]]), time_to_go=True)
    horizon, execute, m = 6, 2, 0.5
    d = gd.GazeDesign(horizon=horizon, execute=execute, ensemble=m)
    assert d.num_plans == 3
    plan = _tagging_plan(horizon)
    policy = rollout.chunk_policy(plan, horizon, execute, d.num_plans, m)
    key = jax.random.key(4)
    traj, _ = rollout.make_rollout(ENV, lambda _: policy, 2, batch_policy=True)(None, params, key)
    got = np.asarray(traj["action"])[0, :, 0]
    noise = [1e-3 * float(jax.random.uniform(jax.random.fold_in(key, t), (4, 1, 1))[0, 0, 0])
             for t in range(49)]
    for t in range(49):
        made = [p for p in range(0, t + 1, execute) if t - p < horizon]  # oldest first
        w = np.exp(-m * np.arange(len(made)))
        vals = np.array([(100 * p + (t - p)) * 1e-6 + noise[p] for p in made])
        np.testing.assert_allclose(got[t], np.sum(w * vals) / w.sum(), atol=1e-7)


def test_design_validation_description_and_training_record():
    with pytest.raises(UserError, match="design.execute must be an integer in"):
        gd.GazeDesign(horizon=4, execute=5)
    with pytest.raises(UserError, match="feedback=False needs setpoint actions"):
        gd.GazeDesign(feedback=False)
    with pytest.raises(UserError, match="design.action must be one of"):
        gd.GazeDesign(action="velocity")
    with pytest.raises(UserError, match="unknown field"):
        gd.GazeDesign.from_config({"horizon": 2, "shape": 1})
    assert gd.GazeDesign.from_config({"ensemble": -1.0}).ensemble is None
    assert gd.PAPER_PROTOCOL.describe() == "per-frame change of gaze; cues: none; servo ω = 300 rad/s"
    d = gd.GazeDesign("goal_offset", 8, 4, 0.1, "asinh", 0.05, True, True)
    assert d.describe() == ("setpoints relative to the goal, chunks of 8 (4 executed per plan, "
                            "overlapping plans ensembled, m = 0.1), asinh-scaled (0.05 rad "
                            "knee); cues: time to go, speech; servo ω = 300 rad/s")
    assert d.layout == ObservationLayout(time_to_go=True, speaking=True) and d.layout.dim == 28
    # How plans are executed is not what is trained: the training record ignores it.
    soft = dataclasses.replace(d, execute=2, ensemble=None, servo_omega=20.0, servo_lead=1)
    assert soft.training_record() == d.training_record()
    assert dataclasses.replace(d, horizon=4).training_record() != d.training_record()
    assert set(gd.TRAINING_FIELDS) | set(gd.EXECUTION_FIELDS) | set(gd.NEW_TRAINING_FIELDS) | set(
        gd.NEW_EXECUTION_FIELDS) == {f.name for f in dataclasses.fields(gd.GazeDesign)}


@pytest.mark.parametrize("feedback", [True, False])
def test_cues_in_env_match_training_pairs(episodes, feedback):
    d = gd.GazeDesign(action="setpoint", time_to_go=True, speaking=True, feedback=feedback)
    ep = episodes.take(np.arange(2))
    pairs, env_actions = gd.training_data(d, ep)
    assert pairs["observation"].shape == (98, 2 * 28)
    params = GazeParams.create(ep, env_actions, action_kind="setpoint", time_to_go=True,
                               speaking=True, feedback=feedback)
    actions = jnp.asarray(gd.chunk_targets(d, ep)[:, :, 0], jnp.float32)   # the human's setpoints
    replay_policy = rollout.Policy(init=lambda k, o, h: jnp.zeros((), jnp.int32),
                                   act=lambda t, o, h, k: (actions[:, t], t + 1))
    pos, _ = make_rollouts(lambda _: replay_policy)(None, params, jax.random.key(0))
    traj, _ = rollout.make_rollout(ENV, lambda _: replay_policy, 2, batch_policy=True)(
        None, params, jax.random.key(0))
    seen = np.asarray(traj["history"]).reshape(-1, 56)
    spk = np.r_[22:28, 50:56]
    np.testing.assert_array_equal(seen[:, spk], pairs["observation"][:, spk])
    own = np.r_[0:4, 28:32]   # own gaze and velocity, both history frames
    np.testing.assert_allclose(seen[:, own], pairs["observation"][:, own], atol=0.1)
    if not feedback:          # the start gaze and zero velocity, whatever the head does
        start = np.repeat(ep.fac[:, 0], 49, axis=0)
        np.testing.assert_allclose(seen[:, 0:2], start, atol=1e-6)
        np.testing.assert_array_equal(seen[:, 2:4], 0.0)
    else:
        np.testing.assert_allclose(seen[:, 0:2], pairs["observation"][:, 0:2], atol=2e-3)
    np.testing.assert_allclose(np.asarray(pos), ep.fac, atol=0.01)
    unknown = dataclasses.replace(ep, speaking=None)
    with pytest.raises(UserError, match="speaking cue needs"):
        GazeParams.create(unknown, env_actions, speaking=True)
    with pytest.raises(UserError, match="speaking cue needs"):
        gd.training_data(d, unknown)


def test_warm_plans_start_from_the_shifted_previous_plan(episodes):
    params = GazeParams.create(episodes, np.array([[-1.0, -1.0], [1.0, 1.0]]), time_to_go=True)
    horizon, execute = 4, 3
    cold = _tagging_plan(horizon)

    def warm(obs, hist, key, previous):   # continue from the previous plan, advanced
        return previous + 1e-3

    policy = rollout.chunk_policy(cold, horizon, execute, warm_plan=warm)
    traj, _ = rollout.make_rollout(ENV, lambda _: policy, 2, batch_policy=True)(
        None, params, jax.random.key(5))
    a = np.asarray(traj["action"])[0, :, 0]
    # Plan 0 (cold) executes steps 0-2: p0[j] = p0[0] + j · 1e-6 (the tagging plan at t = 0).
    np.testing.assert_allclose(a[:3], a[0] + 1e-6 * np.arange(3), atol=1e-9)
    # Plan 1 (step 3) = plan 0 advanced by 3 steps, [p0[3]] padded with p0[3], + 1e-3; plan 2
    # = plan 1 advanced (all p0[3] + 1e-3) + 1e-3.
    p03 = a[0] + 3e-6
    np.testing.assert_allclose(a[3:6], p03 + 1e-3, atol=1e-8)
    np.testing.assert_allclose(a[6:9], p03 + 2e-3, atol=1e-8)
    np.testing.assert_array_equal(
        rollout.shift_plan(jnp.arange(8.0).reshape(4, 2), 3), [[6, 7], [6, 7], [6, 7], [6, 7]])
    np.testing.assert_array_equal(
        rollout.shift_plan(jnp.arange(8.0).reshape(4, 2), 1), [[2, 3], [4, 5], [6, 7], [6, 7]])


def test_dct_basis_chunks(episodes):
    c = gd.dct_basis(8, 8)
    np.testing.assert_allclose(c @ c.T, np.eye(8), atol=1e-12)          # orthonormal
    full = gd.GazeDesign(action="goal_offset", horizon=8, execute=4, basis=8)
    low = gd.GazeDesign(action="goal_offset", horizon=8, execute=4, basis=3)
    assert full.act_dim == 16 and low.act_dim == 6 and "3 DCT coefficients" in low.describe()
    t = gd.chunk_targets(full, episodes)[:, :5]                          # [E, 5, 8, 2]
    goal = np.broadcast_to(episodes.goal[:, None], (4, 5, 2))
    np.testing.assert_allclose(gd.decode(full, gd.encode(full, t), goal) - goal[..., None, :],
                               t, atol=1e-12)                             # M = H: exact
    # M = 3: the least-squares projection on the 3 slowest cosines, by hand.
    u = gd.encode(low, t)
    assert u.shape == (4, 5, 6)
    basis = c[:3]                                                         # [3, 8]
    coef = np.linalg.lstsq(basis.T, t[1, 2, :, 0], rcond=None)[0]
    np.testing.assert_allclose(u[1, 2, 0::2], coef, atol=1e-10)
    smooth = gd.decode(low, u, goal) - goal[..., None, :]
    np.testing.assert_allclose(smooth[1, 2, :, 0], basis.T @ coef, atol=1e-10)
    # A constant chunk (holding still) is represented exactly.
    const = np.full((1, 8, 2), 0.3)
    np.testing.assert_allclose(gd.decode(low, gd.encode(low, const), np.zeros((1, 2))), const,
                               atol=1e-12)
    pairs, env = gd.training_data(low, episodes)
    assert pairs["action"].shape == (4 * 49, 6) and env.shape == (4 * 49 * 8, 2)
    with pytest.raises(UserError, match="design.basis must be an integer in"):
        gd.GazeDesign(horizon=4, execute=2, basis=5)


def test_averaged_plans_are_means_in_radians(episodes):
    """With `inference.average` = m, a plan is the mean of the m best samples *decoded* (rad):
    under the asinh scale that differs from decoding their mean in scaled units."""
    d = gd.GazeDesign(action="goal_offset", horizon=2, execute=2, scale="asinh",
                      asinh_scale=0.02, time_to_go=True)
    near, far = np.zeros(4, np.float32), np.full(4, 0.09, np.float32)  # scaled goal offsets

    class TwoPlanAgent:
        config = SimpleNamespace(inference=SimpleNamespace(average=2, warm_start=None,
                                                           coherence=0.0))

        def best_actions(self, state, obs, key, previous=None):
            return (jnp.broadcast_to(jnp.stack([near, far]), (obs.shape[0], 2, 4)),
                    jnp.full((obs.shape[0], 2), 0.5))

    params = GazeParams.create(episodes, np.array([[-3.0, -3.0], [3.0, 3.0]]),
                               action_kind="setpoint", time_to_go=True)
    traj, _ = rollout.make_rollout(
        ENV, lambda s: design_policy(d, TwoPlanAgent(), s), 2, batch_policy=True)(
        None, params, jax.random.key(0))
    setpoint = np.asarray(traj["action"])[:, 0]                          # [E, 2] step 0
    offset = 0.5 * (0.0 + 0.02 * np.sinh(0.09 / 0.02))                  # mean in rad
    np.testing.assert_allclose(setpoint - episodes.goal, offset, rtol=1e-4)
    assert offset > 4 * 0.02 * np.sinh(0.045 / 0.02)                    # ≠ decoded mean


@pytest.mark.parametrize("agent_name", ["mse", "ibc"])
def test_design_policies_of_both_agents_roll_out(episodes, agent_name):
    """A chunked goal-offset design rolls out an (untrained) MSE and IBC agent alike: the
    policy calls each agent as it can be called (MSE acts without a carry)."""
    from ibc_jax import configs
    from ibc_jax.normalizers import fit_normalization

    d = gd.GazeDesign(action="goal_offset", horizon=4, execute=2, scale="asinh",
                      time_to_go=True, feedback=False)
    pairs, env_actions = gd.training_data(d, episodes)
    c = configs.base_config(agent_name)
    c.network.width = 8
    if agent_name == "ibc":
        c.inference.num_action_samples = 4
        c.inference.langevin_num_iterations = 2
    agent = configs.make_agent(c, pairs["observation"].shape[1], d.act_dim)
    norm = fit_normalization(pairs["observation"], pairs["action"], pairs["action"].min(0),
                             pairs["action"].max(0), agent.action_norm)
    state = agent.init(jax.random.key(0), norm)
    params = GazeParams.create(episodes, env_actions, action_kind="setpoint", time_to_go=True,
                               feedback=False)
    pred, _ = make_rollouts(lambda s: design_policy(d, agent, s))(
        state, params, jax.random.key(1))
    assert pred.shape == (4, 50, 2) and np.isfinite(np.asarray(pred)).all()


def test_a_soft_servo_follows_the_critically_damped_step_response(episodes):
    """`servo_omega` ω sets kp = ω², kv = 2ω; held on a setpoint step of 0.3 rad from rest
    for 5 frames, the head follows x(t) = 0.3 (1 − (1 + ωt) e^(−ωt)) (semi-implicit Euler at
    1500 Hz: within 1 % of the step)."""
    d = gd.GazeDesign(action="goal_offset", horizon=2, execute=1, servo_omega=30.0)
    assert d.describe().endswith("servo ω = 30 rad/s")
    ep = episodes.take(np.arange(1))
    params = GazeParams.create(ep, np.array([[-1.0, -1.0], [1.0, 1.0]]),
                               action_kind="setpoint", servo_omega=d.servo_omega).select(0)
    _, s = reset(jax.random.key(0), params)
    s = s.replace(vel=jnp.zeros(2))
    x0 = np.asarray(s.pos, np.float64)
    sp = jnp.asarray(x0 + 0.3)
    got = []
    for _ in range(5):
        _, s, *_ = step(jax.random.key(0), s, sp, params)
        got.append(np.asarray(s.pos) - x0)
    t = np.arange(1, 6)[:, None] / 30.0
    expected = 0.3 * (1 - (1 + 30 * t) * np.exp(-30 * t))
    np.testing.assert_allclose(np.asarray(got), np.broadcast_to(expected, (5, 2)), atol=3e-3)
    assert expected[0, 0] < 0.3 * 0.3                     # lags: a quarter of the way after 1
    with pytest.raises(UserError, match="servo_omega"):
        gd.GazeDesign(servo_omega=0.0)
    with pytest.raises(UserError, match="servo_lead must be an integer in \\[0, horizon - "
                                        "execute = 4\\]"):
        gd.GazeDesign(horizon=8, execute=4, servo_lead=5)
