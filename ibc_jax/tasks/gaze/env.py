"""The gaze-facilitation environment: the facilitator's head as a PD-controlled particle in
(yaw, pitch), one goal per episode, participants' gaze replayed from the recorded episode.

gymnax style (the protocol of `ibc_jax.rollout`, `ENV`): `GazeParams` is data — the controller
(gains, frame rate, action bounds) and the recorded episode(s) replayed (`EpisodeData`: the
participants' gaze, the goal, the start) — and `reset(key, params)` / `step(key, state, action,
params)` are pure functions (deterministic: the keys are unused). With a batch of episodes in
`params.episode` (leading `[E]`), `GazeParams.batch_axes` tells `vmap` to map the episodes and
share the controller. `make_rollouts` runs a policy over such a batch with `rollout.make_rollout`
(one jitted `lax.scan`), `replay` feeds recorded actions; `ibc_jax.tasks.gaze.gym.GazeGymEnv`
wraps the same functions for gymnasium.

Action semantics (`GazeParams.action_kind`). `"change"` (the paper's; the training data's
action is the change of the facilitator's gaze between consecutive frames): each frame the
policy outputs a change `a` (rad), clipped to `[action_low, action_high]` (the data's
[a_min, a_max] within [-π/2, π/2]); the PD setpoint for that frame is `current gaze + a`.
`"setpoint"`: the action is the absolute gaze setpoint (rad), clipped to the data's setpoint
range [a_min, a_max]; the setpoint is `a` itself (as in the original particle env, where the
action is a position). Either setpoint is clipped to the head's range ±π/2 (the paper's
[-π/2, π/2] action space read as a position range) and held for one frame (1/fps s)
while the PD law `u = kp (setpoint - x) - kv v` is integrated with `substeps` semi-implicit
Euler steps. `fps` is the episodes' frame rate (`Episodes.fps`, from the gaze table).
The gains are critically damped, kp = ω², kv = 2ω, ω = `servo_omega`; the default ω = 300
rad/s settles within a frame (residual (1 + ω/fps) e^(-ω/fps) ≈ 5e-4 of the commanded change
at 30 fps) and fed the ground-truth actions the particle reproduces the human trajectory (see tests
and docs/gaze.md). The observed velocity is the frame difference × fps, as in the data.

Observation: the frame observation of `ibc_jax.tasks.gaze.observation.frame_observations` (21
values; + 1 with the `time_to_go` cue, + 6 with the `speaking` cue, replayed from the
episode), the participants' gaze and mask those of the current frame (the per-frame mask, so
a participant missing on frame k is zeroed and flagged 0 at k, as in the training pairs); a
rollout's policy sees the last `HISTORY` = 2 frames concatenated (42), the first frame tiled
at the episode start. Action chunks are the policy's business
(`rollout.chunk_policy`): the env always executes one step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ibc_jax import rollout
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze.episodes import SPEAKING_DIM, Episodes
from ibc_jax.tasks.gaze.observation import (
    HISTORY,
    face_offsets,
    frame_observations,
    speech_age_fraction,
    time_to_go_fraction,
)

ACTION_KINDS = ("change", "setpoint")


@struct.dataclass
class EpisodeData:
    """One recorded episode (or a batch, with a leading `[E]`): `participants [50, 5, 2]`,
    `mask [50, 5]` the per-frame participant mask (`Episodes.frame_mask`: 1 = present and gaze
    usable on that frame, 0 = padding or missing there, its gaze zeroed), `goal [2]`, `start
    [2]` (gaze at frame 0), `start_vel [2]` (its velocity), `speaking [50, 6]` (0/1 per seat,
    the facilitator first; zeros when unknown), `faces [50, 5, 2]` (each participant's face
    direction, rad; zeros when unknown)."""

    participants: jnp.ndarray
    mask: jnp.ndarray
    goal: jnp.ndarray
    start: jnp.ndarray
    start_vel: jnp.ndarray
    speaking: jnp.ndarray
    faces: jnp.ndarray

    @classmethod
    def from_episodes(cls, eps: Episodes) -> EpisodeData:
        f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
        speaking = (eps.speaking if eps.speaking is not None
                    else np.zeros(eps.fac.shape[:2] + (SPEAKING_DIM,)))
        faces = eps.faces if eps.faces is not None else np.zeros(eps.participants.shape)
        return cls(participants=f32(eps.participants), mask=f32(eps.frame_mask),
                   goal=f32(eps.goal),
                   start=f32(eps.fac[:, 0]), start_vel=f32(eps.vel[:, 0]),
                   speaking=f32(speaking), faces=f32(faces))


@struct.dataclass
class GazeParams:
    """Controller, timing and the replayed episode(s). `fps` [Hz] (the data's), `servo_omega`
    ω [rad/s] of the critically damped PD servo (kp = ω² [1/s²], kv = 2ω [1/s]); bounds `[2]`
    in rad/frame (changes) or rad (setpoints); `episode` one `EpisodeData` or a batch `[E]`;
    `action_kind` "change" | "setpoint"; `time_to_go`, `speaking`, `speech_age`: the observation
    cues;
    `feedback`: whether the observation shows the current gaze (the paper's) or the
    episode's start."""

    episode: EpisodeData
    action_low: jnp.ndarray
    action_high: jnp.ndarray
    fps: float
    gaze_limit: float = float(np.pi / 2)  # head range: setpoints clipped to ±this (rad)
    servo_omega: float = 300.0
    substeps: int = struct.field(pytree_node=False, default=50)
    # Cues outside the paper: the fraction of the episode still to go; speech per seat.
    time_to_go: bool = struct.field(pytree_node=False, default=False)
    # False: the observation holds the episode's start gaze and zero velocity in place of the
    # facilitator's current gaze and velocity (an open-loop plan; `design.GazeDesign.feedback`).
    feedback: bool = struct.field(pytree_node=False, default=True)
    speaking: bool = struct.field(pytree_node=False, default=False)
    # Frames since the speaking cue last changed inside the episode (`observation.
    # speech_age_fraction`, causal).
    speech_age: bool = struct.field(pytree_node=False, default=False)
    # Open loop only: the velocity field shows the episode's start velocity (frames −1 → 0, the
    # recorded head's; causal) instead of zero.
    start_velocity: bool = struct.field(pytree_node=False, default=False)
    # Where each participant's face is, from the goal and from the start (`observation.
    # face_offsets`).
    faces: bool = struct.field(pytree_node=False, default=False)
    action_kind: str = struct.field(pytree_node=False, default="change")

    @classmethod
    def create(cls, episodes: Episodes, actions: np.ndarray, **kwargs) -> GazeParams:
        """Params replaying `episodes` at their frame rate, with action bounds = the per-axis
        [a_min, a_max] of `actions [N, 2]` (the training data's, in the units of
        `action_kind`), within [-π/2, π/2]."""
        if kwargs.get("action_kind", "change") not in ACTION_KINDS:
            raise UserError(f"action_kind must be one of {ACTION_KINDS}, got "
                            f"{kwargs['action_kind']!r}")
        if (kwargs.get("speaking") or kwargs.get("speech_age")) and episodes.speaking is None:
            raise UserError("the speaking cue needs episodes with speech activity")
        if kwargs.get("faces") and episodes.faces is None:
            raise UserError("the faces cue needs episodes with face directions")
        a = np.asarray(actions).reshape(-1, 2)
        low = np.maximum(a.min(0), -np.pi / 2).astype(np.float32)
        high = np.minimum(a.max(0), np.pi / 2).astype(np.float32)
        return cls(episode=EpisodeData.from_episodes(episodes), action_low=jnp.asarray(low),
                   action_high=jnp.asarray(high), fps=float(episodes.fps), **kwargs)

    def with_episodes(self, episodes: Episodes) -> GazeParams:
        """The same controller replaying `episodes`, which must be at its frame rate (a policy
        trained on 30-fps data does not run at 15 fps)."""
        if float(episodes.fps) != float(self.fps):
            raise UserError(f"episodes at {episodes.fps} fps, the environment runs at "
                            f"{self.fps} fps (the training data's)")
        if (self.speaking or self.speech_age) and episodes.speaking is None:
            raise UserError("the speaking cue needs episodes with speech activity")
        if self.faces and episodes.faces is None:
            raise UserError("the faces cue needs episodes with face directions")
        return self.replace(episode=EpisodeData.from_episodes(episodes))

    def batch_axes(self) -> GazeParams:
        """`vmap` axes: episodes mapped along their leading axis, the controller shared."""
        return self.replace(episode=0, action_low=None, action_high=None, fps=None,
                            gaze_limit=None, servo_omega=None)

    def select(self, i) -> GazeParams:
        """The params of episode `i` of a batch."""
        return self.replace(episode=jax.tree_util.tree_map(lambda x: x[i], self.episode))

    @property
    def num_steps(self) -> int:
        """Control steps per episode (49 for 50 frames)."""
        return self.episode.participants.shape[-3] - 1


@struct.dataclass
class GazeState:
    """`pos [2]` gaze (rad), `vel [2]` head angular velocity (rad/s), `obs_vel [2]` frame
    difference × fps, `k` frame index."""

    pos: jnp.ndarray
    vel: jnp.ndarray
    obs_vel: jnp.ndarray
    k: jnp.ndarray


def _frame_obs(params: GazeParams, state_pos, obs_vel, k):
    data = params.episode
    parts = jax.lax.dynamic_index_in_dim(data.participants, k, axis=0, keepdims=True)
    mask = jax.lax.dynamic_index_in_dim(data.mask, k, axis=0, keepdims=True)  # [1, 5]
    last = data.participants.shape[0] - 1
    ttg = jnp.reshape(time_to_go_fraction(k, last), (1, 1)) if params.time_to_go else None
    spk = (jax.lax.dynamic_index_in_dim(data.speaking, k, axis=0, keepdims=True)
           if params.speaking else None)
    age = (jnp.reshape(speech_age_fraction(data.speaking, k, last, xp=jnp), (1, 1))
           if params.speech_age else None)
    faces = (face_offsets(jax.lax.dynamic_index_in_dim(data.faces, k, axis=0, keepdims=True),
                          mask, data.goal, data.start, xp=jnp) if params.faces else None)
    if not params.feedback:
        state_pos = data.start
        obs_vel = data.start_vel if params.start_velocity else jnp.zeros_like(obs_vel)
    return frame_observations(state_pos[None], obs_vel[None], data.goal, parts, mask,
                              xp=jnp, time_to_go=ttg, speaking=spk, speech_age=age,
                              faces=faces)[0]


def reset(key: jax.Array, params: GazeParams):
    """`(frame observation [21], state)` at frame 0 of the episode in `params` (`key` unused)."""
    del key
    k = jnp.zeros((), jnp.int32)
    data = params.episode
    obs = _frame_obs(params, data.start, data.start_vel, k)
    return obs, GazeState(pos=data.start, vel=jnp.zeros(2), obs_vel=data.start_vel, k=k)


def pd_frame(params: GazeParams, pos, vel, setpoint):
    """Integrates the PD law over one frame (1 / fps s); returns `(pos, vel)`."""
    dt = 1.0 / (params.fps * params.substeps)
    kp, kv = params.servo_omega * params.servo_omega, 2.0 * params.servo_omega

    def sub(carry, _):
        x, v = carry
        v = v + (kp * (setpoint - x) - kv * v) * dt
        return (x + v * dt, v), None

    (pos, vel), _ = jax.lax.scan(sub, (pos, vel), None, length=params.substeps)
    return pos, vel


def step(key: jax.Array, state: GazeState, action, params: GazeParams):
    """One control step (one frame; `key` unused). Returns `(frame observation [21], state,
    reward, done, info)`; reward = −distance to the goal (rad); done once frame 49 is reached;
    `info = {"pos": gaze after the step [2]}`. `action [2]` (rad): a change of gaze or the
    setpoint itself (`params.action_kind`), clipped to the params' bounds."""
    del key
    a = jnp.clip(action, params.action_low, params.action_high)
    target = state.pos + a if params.action_kind == "change" else a
    setpoint = jnp.clip(target, -params.gaze_limit, params.gaze_limit)
    pos, vel = pd_frame(params, state.pos, state.vel, setpoint)
    obs_vel = (pos - state.pos) * params.fps
    k = state.k + 1
    obs = _frame_obs(params, pos, obs_vel, k)
    reward = -jnp.linalg.norm(pos - params.episode.goal)
    done = k >= params.num_steps
    return obs, GazeState(pos=pos, vel=vel, obs_vel=obs_vel, k=k), reward, done, {"pos": pos}


ENV = rollout.Env(reset=reset, step=step, flatten=lambda obs: obs,
                  num_steps=lambda params: params.num_steps,
                  batch_axes=lambda params: params.batch_axes())


def make_rollouts(policy_fn):
    """`rollouts(policy_state, params, key) -> (positions [E, 50, 2], actions [E, 49, 2])`:
    the policy of `policy_fn(policy_state)` (a batch policy: it acts on all `E` episodes of
    `params` at once, e.g. `rollout.agent_policy`) in closed loop, one jitted scan."""
    run = rollout.make_rollout(ENV, policy_fn, HISTORY, batch_policy=True)

    def rollouts(policy_state, params: GazeParams, key: jax.Array):
        trajectory, _ = run(policy_state, params, key)
        return positions(params, trajectory), trajectory["action"]

    return rollouts


def positions(params: GazeParams, trajectory: dict) -> jnp.ndarray:
    """`[E, 50, 2]`: each episode's start and the gaze after each of its steps."""
    return jnp.concatenate([params.episode.start[:, None], trajectory["info"]["pos"]], axis=1)


def replay_policy(actions) -> rollout.Policy:
    """A batch policy playing `actions [E, T, 2]` (e.g. the recorded ones) step by step."""
    return rollout.Policy(init=lambda key, obs, hist: jnp.zeros((), jnp.int32),
                          act=lambda t, obs, hist, key: (actions[:, t], t + 1))


def replay(params: GazeParams, actions) -> jnp.ndarray:
    """`positions [E, 50, 2]` of the controller fed `actions [E, 49, 2]` (ground truth: the
    recorded trajectory back, within the PD residual)."""
    return make_rollouts(replay_policy)(jnp.asarray(actions, jnp.float32), params,
                                        jax.random.key(0))[0]
