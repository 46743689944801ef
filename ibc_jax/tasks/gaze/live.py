"""The live facilitator: where and when to look next, and how to move there, one tick per frame.

Each tick (1 / fps s) takes what a robot observes now (`LiveObs`: the participants' faces, their
gaze, who speaks) and its own head (`LiveState`), never the future:

1. *timers* are updated: seconds since each seat's speech last changed, since the speaker set
   last changed, since the head last moved fast (> `metrics.SHIFT_SPEED`), each clipped;
2. *features* (`LIVE_LAYOUT`, named fields) are built from them;
3. a *selector* proposes the next fixation target (yaw, pitch) — skipped while a shift is under
   way: the head commits to a shift as people do;
4. the *executor* launches a shift when the proposal lies more than `launch_rad` from the
   current fixation and the head has dwelt at least `min_dwell_s`: a minimum-jerk movement to
   the target over `timing.frames(amplitude)` (`primitives`), executed without re-planning.

A selector is a pair of pure functions like `rollout.Policy`: `init(key, features) -> carry`,
`propose(carry, features, key) -> (target [2], carry)`; `selectors` makes them of trained
models (`agent_selector`: an IBC / MSE agent, whose IBC carry is its previous target;
`hazard_selector`: *when* apart from *where*, `LiveConfig.target = "hazard"`),
`ibc_jax.tasks.gaze.rules` the scripted ones. `tick` is one jittable step (the runtime
`facilitator.Facilitator` compiles it once); `session_runner` scans it over a whole recorded
session. What the selectors learn from the human — the same features with the human's own gaze
as the head, and the labels — is `teacher`.

Angles are (yaw, pitch) in rad in the facilitator's convention ((0, 0) = the table's centre,
the 360° camera; yaw > 0 toward the facilitator's right, pitch > 0 up); times in s unless
named `_frames`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS, SPEAKING_DIM
from ibc_jax.tasks.gaze.observation import FieldLayout
from ibc_jax.tasks.gaze.primitives import ShiftTiming, shift_position
from ibc_jax.tasks.gaze.session import SessionStream

P = MAX_PARTICIPANTS


TARGETS = ("next_fixation", "fixation_ahead", "hazard")
WHERE_FRAMES = ("world", "head")


@dataclasses.dataclass(frozen=True)
class LiveConfig:
    """How the facilitator ticks: `fps` (the policy's frame rate, its training data's);
    `target` — what a selector proposes: `"next_fixation"` (where the next fixation lands and
    in how long the shift there starts: `[yaw, pitch, u]`, u = asinh(onset / `onset_scale_s`);
    the shift is launched when it starts on the next frame), `"fixation_ahead"` (where
    the head should be `lookahead_frames` later: `[yaw, pitch]`, launched at once) or
    `"hazard"` (`[yaw, pitch, fire]`: a *when* model — the probability that the human's next
    shift starts on this tick, learned from the shift-start indicator — is drawn on every
    tick; when it fires, the agent draws where the next fixation lands, trained on the last
    `where_frames` fixation frames before each of the human's shifts; `hazard_gain` scales
    its probability, fitted so that the facilitator run live over its training sessions shifts
    as often as the human did there; `launch_rate`, `rate_tau_s` > 0: the gain is then
    steered on line so that the robot launches `launch_rate` shifts per fixating tick (what
    it needed on the training sessions), time constant `rate_tau_s` (`RateControl`);
    `face_candidates`: an IBC agent scores the present
    participants' faces beside its uniform candidates);
    `where_frame` — where the agent's targets are measured from: `"world"` (the robot's
    frame) or `"head"` (from the head's current gaze: the agent learns the shift `landing −
    gaze` from features whose faces are seen from the head too, `head_frame`, so "stay where
    it looks" and "turn to that face" are the same input whatever the head's position);
    `launch_rad` (a target this far from the current fixation starts a shift; smaller moves
    are left to the eyes), `min_dwell_s` (no new shift sooner after landing),
    `confirm_frames` (a shift is launched once that many proposals in a row agree, within
    `confirm_rad`, on a target away from the fixation: a stochastic selector's stray draws
    then start no shift), `clip_s` (timers saturate here), `timing` (shift durations)."""

    fps: float = 30.0
    target: str = "next_fixation"
    lookahead_frames: int = 1
    onset_scale_s: float = 0.1
    where_frames: int = 6
    hazard_gain: float = 1.0
    launch_rate: float = 0.0
    rate_tau_s: float = 0.0
    face_candidates: bool = False
    where_frame: str = "world"
    launch_rad: float = 0.2
    min_dwell_s: float = 0.2
    confirm_frames: int = 1
    confirm_rad: float = 0.15
    clip_s: float = 4.0
    timing: ShiftTiming = ShiftTiming()

    def __post_init__(self):
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"LiveConfig.fps must be > 0, got {self.fps}")
        if self.target not in TARGETS:
            raise ValueError(f"LiveConfig.target must be one of {TARGETS}, got {self.target!r}")
        if self.where_frame not in WHERE_FRAMES:
            raise ValueError(f"LiveConfig.where_frame must be one of {WHERE_FRAMES}, got "
                             f"{self.where_frame!r}")
        if (self.lookahead_frames < 0 or self.launch_rad <= 0 or self.min_dwell_s < 0
                or self.onset_scale_s <= 0 or self.confirm_frames < 1 or self.confirm_rad <= 0
                or self.where_frames < 1 or not (np.isfinite(self.hazard_gain)
                                                 and self.hazard_gain > 0)
                or not (0 <= self.launch_rate < 1) or self.rate_tau_s < 0):
            raise ValueError("LiveConfig: lookahead_frames >= 0, launch_rad > 0, "
                             "onset_scale_s > 0, min_dwell_s >= 0, confirm_frames >= 1, "
                             "confirm_rad > 0, where_frames >= 1, hazard_gain > 0, "
                             "0 <= launch_rate < 1 and rate_tau_s >= 0 are required")

    @property
    def act_dim(self) -> int:
        """What the selector's agent predicts: 3 values (`next_fixation`) or 2."""
        return 3 if self.target == "next_fixation" else 2

    @property
    def proposal_dim(self) -> int:
        """What a selector proposes to the executor: 3 values (`next_fixation`: the onset's
        u; `hazard`: fire) or 2."""
        return 2 if self.target == "fixation_ahead" else 3

    def onset_s(self, proposal):
        """Seconds until the proposed shift starts (0: now) from a proposal
        `[..., proposal_dim]`."""
        if self.target == "fixation_ahead":
            return jnp.zeros(proposal.shape[:-1])
        if self.target == "hazard":
            return jnp.where(proposal[..., 2] > 0.5, 0.0, self.clip_s)
        return self.onset_scale_s * jnp.sinh(jnp.maximum(proposal[..., 2], 0.0))

    def encode_onset(self, onset_s):
        return np.arcsinh(np.asarray(onset_s) / self.onset_scale_s)

    @property
    def rate_control(self) -> RateControl | None:
        """The on-line steering of the hazard gain, or None (off: `rate_tau_s` or
        `launch_rate` is 0)."""
        if self.rate_tau_s <= 0 or self.launch_rate <= 0:
            return None
        return RateControl(self.launch_rate, self.rate_tau_s * self.fps, self.launch_rad)


class RateControl(NamedTuple):
    """Keeps a hazard selector's launches at `rate` per fixating tick: after every fixating
    tick, log gain += (rate − launched) / (rate · `tau_ticks`) — a launch lowers the gain, a
    quiet tick raises it, and a rate error decays with a time constant of about `tau_ticks`
    ticks; the gain stays in [`GAIN_RANGE`]. A fire counts as launched when its target lies
    more than `launch_rad` from the head (the executor's rule without a minimum dwell).
    It sees only the robot's own launches: no access to the human's."""

    rate: float
    tau_ticks: float
    launch_rad: float


_FIELDS = (("gaze", 2), ("since_shift", 1), ("faces", 2 * P), ("present", P),
           ("face_distance", P), ("participants", 2 * P), ("gaze_valid", P),
           ("speaking", SPEAKING_DIM), ("since_change", SPEAKING_DIM), ("since_turn", 1))
FAR_RAD = np.pi  # `face_distance` of an absent participant


class LiveLayout(FieldLayout):
    """The selector's input: named fields of one flat vector (51 values). `gaze`: the head's
    current (yaw, pitch); `since_shift`: s since it last moved fast; `faces`, `present`: each
    participant's face direction and presence; `face_distance`: how far (rad, Euclidean in
    (yaw, pitch), as `metrics.looked_at`) the head is from each face (`FAR_RAD` where absent):
    whom it looks at, made explicit; `participants`, `gaze_valid`: their gaze;
    `speaking`, `since_change`: speech per seat (the facilitator first) and s since it last
    changed; `since_turn`: s since the speaker set last changed."""

    fields = _FIELDS
    what = "live features"


LIVE_LAYOUT = LiveLayout()


@struct.dataclass
class LiveObs:
    """What the robot observes on one tick: `faces [5, 2]` where it must look to look at each
    participant's face, `present [5]`, `participants [5, 2]` their gaze (zero where unknown),
    `gaze_valid [5]`, `speaking [6]` (the robot / facilitator first)."""

    faces: jnp.ndarray
    present: jnp.ndarray
    participants: jnp.ndarray
    gaze_valid: jnp.ndarray
    speaking: jnp.ndarray

    @classmethod
    def from_stream(cls, s: SessionStream) -> LiveObs:
        """The whole session's observations, `[T, …]` (float32)."""
        f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
        return cls(faces=f32(s.faces), present=f32(s.present), participants=f32(s.participants),
                   gaze_valid=f32(s.gaze_valid), speaking=f32(s.speaking))


@struct.dataclass
class LiveState:
    """The facilitator between ticks: the head `pos [2]` and its current fixation `fix [2]`;
    a shift under way (`shifting`, from `shift_start` to `shift_target` over `shift_frames`,
    `shift_t` frames in); `dwell` frames since the last landing; the `candidate [2]` target
    the last `votes` proposals agreed on; the timers (s); the last
    observed `speaking [6]`; the selector's carry."""

    pos: jnp.ndarray
    fix: jnp.ndarray
    shifting: jnp.ndarray
    shift_start: jnp.ndarray
    shift_target: jnp.ndarray
    shift_t: jnp.ndarray
    shift_frames: jnp.ndarray
    dwell: jnp.ndarray
    candidate: jnp.ndarray
    votes: jnp.ndarray
    since_shift: jnp.ndarray
    since_change: jnp.ndarray
    since_turn: jnp.ndarray
    last_speaking: jnp.ndarray
    selector: Any


class Selector(NamedTuple):
    init: Callable
    propose: Callable


def features(cfg: LiveConfig, pos, since_shift, obs: LiveObs, since_change, since_turn):
    """The selector's input `[51]` (`LIVE_LAYOUT` order) from the head, the observation and the
    timers (numpy or jax inputs; jax out)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32).reshape(-1)
    faces = jnp.asarray(obs.faces, jnp.float32).reshape(P, 2)
    distance = jnp.where(jnp.asarray(obs.present).reshape(P) > 0,
                         jnp.minimum(jnp.linalg.norm(faces - f32(pos), axis=-1), FAR_RAD),
                         FAR_RAD)
    return jnp.concatenate([f32(pos), f32(since_shift), f32(obs.faces), f32(obs.present),
                            f32(distance), f32(obs.participants), f32(obs.gaze_valid), f32(obs.speaking),
                            f32(since_change), f32(since_turn)])


def head_frame(feat):
    """`feat [..., 51]` with every present face seen from the head (`faces − gaze`, absent
    faces 0): the *where* model's input under `where_frame = "head"` (numpy or jax)."""
    xp = jnp if isinstance(feat, jax.Array) else np
    gaze = LIVE_LAYOUT.get(feat, "gaze")
    faces = LIVE_LAYOUT.get(feat, "faces").reshape(feat.shape[:-1] + (P, 2))
    present = LIVE_LAYOUT.get(feat, "present")[..., None] > 0
    rel = xp.where(present, faces - gaze[..., None, :], 0.0).astype(feat.dtype)
    cut = LIVE_LAYOUT.slice("faces")
    return xp.concatenate([feat[..., :cut.start], rel.reshape(feat.shape[:-1] + (2 * P,)),
                           feat[..., cut.stop:]], axis=-1)


def where_pairs(cfg: LiveConfig, feat, labels):
    """`(inputs, targets)` of the *where* agent from world-frame features `[N, 51]` and
    labels `[N, act_dim]` (yaw, pitch first): as they are, or under `where_frame = "head"`
    `head_frame(feat)` and the landing relative to the head's gaze."""
    if cfg.where_frame == "world":
        return feat, labels
    gaze = LIVE_LAYOUT.get(feat, "gaze")
    return head_frame(feat), np.concatenate([labels[:, :2] - gaze, labels[:, 2:]], axis=-1)


def _speech_timers(cfg: LiveConfig, state: LiveState, speaking):
    dt = 1.0 / cfg.fps
    changed = speaking != state.last_speaking
    since_change = jnp.where(changed, 0.0, jnp.minimum(state.since_change + dt, cfg.clip_s))
    since_turn = jnp.where(changed.any(), 0.0, jnp.minimum(state.since_turn + dt, cfg.clip_s))
    return since_change, since_turn


def reset(cfg: LiveConfig, selector: Selector, pos, obs: LiveObs, key) -> LiveState:
    """The state before the first tick: the head at `pos [2]`, fixating there, timers full
    (nothing has happened yet), the selector's carry from the first observation."""
    pos = jnp.asarray(pos, jnp.float32)
    full = jnp.full((SPEAKING_DIM,), cfg.clip_s, jnp.float32)
    since_shift = jnp.float32(cfg.clip_s)
    feat = features(cfg, pos, since_shift, obs, full, jnp.float32(cfg.clip_s))
    return LiveState(pos=pos, fix=pos, shifting=jnp.bool_(False), shift_start=pos,
                     shift_target=pos, shift_t=jnp.float32(0), shift_frames=jnp.float32(1),
                     dwell=jnp.float32(1e6), candidate=pos, votes=jnp.int32(0),
                     since_shift=since_shift, since_change=full,
                     since_turn=jnp.float32(cfg.clip_s),
                     last_speaking=jnp.asarray(obs.speaking, jnp.float32),
                     selector=selector.init(key, feat))


class TickOut(NamedTuple):
    """What a tick commands: the head's `pos [2]` after it, the fixation `target [2]` it is
    on or shifting to, `shifting` (bool), `launched` (a shift began this tick)."""

    pos: jnp.ndarray
    target: jnp.ndarray
    shifting: jnp.ndarray
    launched: jnp.ndarray


def _proposal(cfg: LiveConfig, out):
    """A selector's `(proposal, carry)` with the proposal `[proposal_dim]` float32 (a
    rule's `[2]` target means: now)."""
    proposal, carry = out
    proposal = jnp.asarray(proposal, jnp.float32)
    if proposal.shape[-1] < cfg.proposal_dim:
        now = 1.0 if cfg.target == "hazard" else 0.0
        proposal = jnp.concatenate([proposal, jnp.full((cfg.proposal_dim - proposal.shape[-1],),
                                                       now)])
    return proposal, carry


def tick(cfg: LiveConfig, selector: Selector, state: LiveState, obs: LiveObs, key
         ) -> tuple[LiveState, TickOut]:
    """One frame: timers, features, a proposal (not while shifting), the executor (module
    doc). Pure; jit it with `cfg` and `selector` static."""
    since_change, since_turn = _speech_timers(cfg, state, obs.speaking)
    feat = features(cfg, state.pos, state.since_shift, obs, since_change, since_turn)
    hold = jnp.concatenate([state.shift_target, jnp.zeros((cfg.proposal_dim - 2,))])
    proposal, carry = jax.lax.cond(
        state.shifting, lambda: (hold, state.selector),
        lambda: _proposal(cfg, selector.propose(state.selector, feat, key)))
    target = proposal[:2]
    due = cfg.onset_s(proposal) < 1.5 / cfg.fps   # the shift starts on the next frame
    wants = (~state.shifting) & due & (jnp.linalg.norm(target - state.fix) > cfg.launch_rad)
    agrees = jnp.linalg.norm(target - state.candidate) <= cfg.confirm_rad
    votes = jnp.where(wants, jnp.where(agrees & (state.votes > 0), state.votes + 1, 1), 0)
    candidate = jnp.where(wants & ~(agrees & (state.votes > 0)), target, state.candidate)
    launch = wants & (votes >= cfg.confirm_frames) & (state.dwell >= cfg.min_dwell_s * cfg.fps)
    votes = jnp.where(launch, 0, votes)
    amplitude = jnp.linalg.norm(target - state.pos)
    shifting = state.shifting | launch
    start = jnp.where(launch, state.pos, state.shift_start)
    goal = jnp.where(launch, target, state.shift_target)
    frames = jnp.where(launch, cfg.timing.frames(amplitude, cfg.fps, jnp), state.shift_frames)
    shift_t = jnp.where(launch, 0.0, state.shift_t) + shifting.astype(jnp.float32)
    pos = jnp.where(shifting, shift_position(start, goal, 0.0, frames, shift_t, jnp), state.fix)
    landed = shifting & (shift_t >= frames)
    fix = jnp.where(landed, goal, state.fix)
    dwell = jnp.where(landed, 0.0, jnp.where(shifting, state.dwell, state.dwell + 1.0))
    fast = jnp.linalg.norm(pos - state.pos) * cfg.fps > metrics.SHIFT_SPEED
    since_shift = jnp.where(fast, 0.0, jnp.minimum(state.since_shift + 1.0 / cfg.fps,
                                                   cfg.clip_s))
    new = state.replace(pos=pos, fix=fix, shifting=shifting & ~landed, shift_start=start,
                        shift_target=goal, shift_t=shift_t, shift_frames=frames, dwell=dwell,
                        candidate=candidate, votes=votes.astype(jnp.int32),
                        since_shift=since_shift, since_change=since_change,
                        since_turn=since_turn, last_speaking=obs.speaking, selector=carry)
    return new, TickOut(pos=pos, target=jnp.where(shifting, goal, fix), shifting=shifting,
                        launched=launch)


def session_runner(cfg: LiveConfig, selector_fn: Callable[[Any], Selector]):
    """`run(selector_state, stream, key) -> {"pos": [T, 2], "target": [T, 2], "shifting":
    [T], "launched": [T]}` (NumPy): the facilitator live over a whole recorded session from
    the human's gaze on its first frame, one jitted `lax.scan` over the frames (frame 0: the
    start; `pos[t]` is where the head is on frame t). `selector_fn(selector_state)` builds the
    selector from what it closes over (e.g. an `AgentState`), so one compilation serves every
    state of that structure and every session of that length."""

    @jax.jit
    def scan(selector_state, start, obs: LiveObs, key):
        selector = selector_fn(selector_state)
        first = jax.tree_util.tree_map(lambda x: x[0], obs)
        state = reset(cfg, selector, start, first, jax.random.fold_in(key, 2**31))

        def body(s, inputs):
            o, t = inputs
            return tick(cfg, selector, s, o, jax.random.fold_in(key, t))

        num = obs.speaking.shape[0]
        _, out = jax.lax.scan(body, state, (obs, jnp.arange(num)))
        return {"pos": jnp.concatenate([start[None], out.pos[:-1]]),
                "target": jnp.concatenate([start[None], out.target[:-1]]),
                "shifting": out.shifting, "launched": out.launched}

    def run(selector_state, stream: SessionStream, key, start=None,
            obs: LiveObs | None = None) -> dict[str, np.ndarray]:
        """`start [2]`: the head's first position (default: the human's first gaze);
        `obs`: the observations (default: the stream's)."""
        head = stream.fac[0] if start is None else start
        out = scan(selector_state, jnp.asarray(np.asarray(head, np.float32)),
                   LiveObs.from_stream(stream) if obs is None else obs, key)
        return {k: np.asarray(v) for k, v in out.items()}

    return run
