"""How a gaze policy's action and observation are represented: the design the experiments vary.

`GazeDesign` (frozen, hashable) is one point of the design space, for IBC and MSE alike:

* `action` — what one step's action means for the PD servo of `ibc_jax.tasks.gaze.env`:
  - `"change"` (the paper's): the change of gaze over the next frame, a = G[k+1] − G[k] (rad);
    the env's setpoint is the *current* gaze + a, so errors add up over the 49 steps.
  - `"setpoint"`: the absolute gaze setpoint for the next frame, a = G[k+1] (rad): what an
    action means in the original particle env; errors do not compound.
  - `"goal_offset"`: the same absolute setpoint, expressed relative to the episode's goal
    (which is in the observation): a = G[k+1] − goal (rad), decoded to goal + a. "At the
    goal" is then a = 0, whatever the goal.
* `horizon` H, `execute` k — action chunks: the policy predicts the H next steps' actions
  (`act_dim` = 2H, step-major: [a_yaw(k+1), a_pitch(k+1), a_yaw(k+2), ...]) and the rollout
  executes k of them before re-planning (receding horizon; H = k = 1 is the paper's per-step
  policy). Chunk steps past the episode's end are padded with "stay": change 0, setpoint
  G[49], goal offset 0.
* `ensemble` — temporal ensembling of overlapping chunks (ACT, Zhao et al. 2023): the action
  executed at a step is the weighted mean of every still-valid chunk's prediction for that
  step, weights exp(−m·i) with i = 0 for the oldest chunk; `None`: only the newest chunk.
* `basis` M — 0: the agent sees the H steps of a chunk as they are; M ≥ 1 (≤ H): the first M
  coefficients of the chunk's orthonormal DCT-II along time, per axis (`act_dim` = 2M): the
  chunk is then the smooth curve those coefficients span (the H − M highest frequencies are
  dropped from the targets), in fewer dimensions for the sampler.
* `scale` — how actions are scaled before the agent sees them: `"linear"` (as they are) or
  `"asinh"`: u = s·asinh(a / s), s = `asinh_scale` (rad), decoded a = s·sinh(u / s); near-linear
  for |a| ≪ s and logarithmic beyond, so small values (holding still, being at the goal) keep
  their precision under the agent's min-max / standard normalisation of a heavy-tailed range.
* `time_to_go`, `speaking` — observation cues (`ibc_jax.tasks.gaze.observation`): the fraction
  of the episode still to go, and every seat's speech activity.
* `servo_omega` ω (rad/s) — the bandwidth of the env's critically damped PD servo (kp = ω²,
  kv = 2ω): 300 (the default) settles within a frame, so the head is where the setpoint says;
  a lower ω (e.g. 30: a time constant of one frame at 30 fps) low-passes the setpoints, as the
  original particle env's soft servo does (kp 10, kv 5). It changes how plans are executed,
  not what the policy learns. `servo_lead` L (frames): each executed step takes the plan's
  setpoint L steps ahead (0 ≤ L ≤ H − k), feed-forward for the soft servo's lag (a critically
  damped servo trails a moving setpoint by 2/ω s: 2 frames at ω = 30 rad/s, 30 fps).
* `feedback` — True (the paper's): the observation holds the facilitator's current gaze and
  velocity; False: the episode's start gaze and zero velocity instead, so the policy is an
  open-loop plan of setpoints from (start, goal, time to go, the others' gaze and speech) and
  never sees its own deviations (meant for setpoint actions, whose errors do not compound).

* `action = "shift"` — decisive shifts (`ibc_jax.tasks.gaze.shifts`): the action is the plan of
  at most `shifts` (1 or 2) shifts — when each starts (frames from now) and, with 2, where the
  first lands relative to the goal — and the policy (`policy.shift_policy`) executes each as
  one minimum-jerk movement of `shift_t0_s + shift_k_s_per_rad · amplitude` seconds, the last
  one landing on the goal, re-planned every frame (`replan = "frame"`) or only on an event
  (`"event"`: the first frame, a change of the speaking cue, a landing) until a shift is
  launched, then never during it; `micro_motion` σ (rad) adds N(0, σ²) per frame and axis to
  the executed setpoints (a head's fixational micro-motion and its estimator's noise, which the
  human's trajectories carry); `continue_start` — a shift under way when the episode begins
  (start speed above the I-VT threshold, towards where the plan's first shift lands, due within
  `policy.CONTINUE_WITHIN` frames) is continued from frame 0 with that velocity
  (`primitives.continuation`) instead of started from rest; `end_in_flight` — the shift to the
  goal whose planned onset leaves too little time to land by frame 49 passes the goal on frame 49
  in flight (as the human's head does when an episode ends mid-shift) instead of being launched
  early to land at rest (`policy.shift_policy`); `landing_mode_radius` r (rad, > 0; IBC with
  `inference.average`) — the first landing is the mean of the averaged samples within r of the
  best sample's landing (its mode), not of all of them; `landing_vote` q (a share in (0, 1];
  IBC with `inference.average`) — the averaged samples vote: the plan has an intermediate
  landing when the samples whose first landing lies farther than `policy.SNAP` from the goal
  carry at least q of the weight, and is then their mean, else the mean of the others (a
  discrete *whether* before the continuous *when* and *where*); `sampled_vote` m' (> 0) — the
  same vote against a share drawn once per episode from U(0, 1), so that a plan has two
  shifts as often as the samples' weight says, the plan the mean of the m' best samples of
  the winning kind (with `inference.average` > m': the vote counts more samples than the mean
  averages); `vote_pool` (with `sampled_vote`) — the share drawn is compared with the mean vote
  over the frames so far, every frame's samples pooled, not with the frame's own (a plan
  re-made every frame until launch would otherwise take two shifts the first time one frame's
  noisy vote reaches the share); `onset_memory` μ ∈ [0, 1) (with `replan = "frame"`) — each
  re-plan's absolute onsets T1, T2 enter the carried plan as μ · carried + (1 − μ) · new (an
  exponential average over the frames, the first frame's plan as it is): every frame's plan
  targets the same human onsets, so averaging them removes the sampling noise of one frame's
  plan, which a launch at the first frame whose onset is due would otherwise act on;
  `onset_threshold` θ ∈ (0, 1] — *when* from a second energy (`ibc_jax.tasks.gaze.onset`: over
  the frame the human's gaze crosses half of start → goal, exhaustive, trained beside the agent):
  the first shift is launched on the first frame k with P(crossing ≤ k + d/2 | observation) ≥ θ
  (d its duration to the goal), not when the plan's T1 is due, and the plan's T2 moves with it;
  the agent still says where the first shift lands and whether there is a second;
  `onset_from_plan` — d/2 is the frames from the plan's first onset to its own half-way crossing
  (by way of the first landing for two shifts), so that the plan crosses when the energy says;
  `onset_spread` w — θ is drawn once per episode from U(θ − w, θ + w) (w = θ = 0.5: the crossing
  frame is a draw from the energy's distribution, as the human's is, where θ alone is its
  quantile θ: the median for 0.5, the best single time for a squared error). Open loop
  only (`feedback=False`), one step per plan.
* `speech_age` — a causal cue: frames since the speaking cue last changed inside the episode
  (`observation.speech_age_fraction`); `start_velocity` — open loop, the velocity field shows
  the episode's start velocity (frames −1 → 0: a shift under way when the episode begins)
  instead of zero; `faces` — where each participant's face is, from the goal and from the start
  (`observation.face_offsets`: whether the goal is a face, which one, and whether the head is on
  one now; measured in docs/gaze_study.md §D10).

The fields split into what a design trains (`TRAINING_FIELDS`: the action representation and
the cues) and how its plans are executed (`EXECUTION_FIELDS`); designs that differ only in the
latter share their checkpoints. `chunk_targets` builds the training targets from recorded
`Episodes`; `encode` / `decode` map between env units (rad) and what the agent learns;
`training_data` gives the agent's training pairs and the env's action bounds; `env_kind` tells
the env how to read one step's action. How a trained agent acts under a design:
`ibc_jax.tasks.gaze.policy`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import primitives, shifts
from ibc_jax.tasks.gaze.episodes import Episodes
from ibc_jax.tasks.gaze.observation import ObservationLayout, episode_observations, stack_history

ACTIONS = ("change", "setpoint", "goal_offset", "shift")
SCALES = ("linear", "asinh")
REPLANS = ("frame", "event")
# What a design trains (the rest says how its trained plans are sampled and executed: a design
# that differs only there evaluates the same checkpoints).
TRAINING_FIELDS = ("action", "horizon", "scale", "asinh_scale", "time_to_go", "speaking",
                   "feedback", "basis")
EXECUTION_FIELDS = ("execute", "ensemble", "servo_omega", "servo_lead")
# Fields added with the "shift" action: in a record only where they differ from their defaults,
# so the designs that came before them keep their run directories.
NEW_TRAINING_FIELDS = ("shifts", "speech_age", "start_velocity", "faces")
NEW_EXECUTION_FIELDS = ("replan", "micro_motion", "shift_t0_s", "shift_k_s_per_rad",
                        "continue_start", "end_in_flight", "landing_mode_radius",
                        "landing_vote", "sampled_vote", "vote_pool", "medoid", "onset_memory",
                        "onset_threshold", "onset_from_plan", "onset_spread")


@dataclasses.dataclass(frozen=True)
class GazeDesign:
    """One action representation + observation cues (see the module docstring). Defaults: the
    paper's protocol (per-frame change, one step, no cues)."""

    action: str = "change"
    horizon: int = 1
    execute: int = 1
    ensemble: float | None = None
    scale: str = "linear"
    asinh_scale: float = 0.05
    time_to_go: bool = False
    speaking: bool = False
    feedback: bool = True
    basis: int = 0
    servo_omega: float = 300.0
    servo_lead: int = 0
    shifts: int = 1
    speech_age: bool = False
    start_velocity: bool = False
    faces: bool = False
    replan: str = "frame"
    micro_motion: float = 0.0
    shift_t0_s: float = 0.25
    shift_k_s_per_rad: float = 0.22
    continue_start: bool = False
    end_in_flight: bool = False
    landing_mode_radius: float = 0.0
    landing_vote: float = 0.0
    sampled_vote: int = 0
    vote_pool: bool = False
    medoid: bool = False
    onset_memory: float = 0.0
    onset_threshold: float = 0.0
    onset_from_plan: bool = False
    onset_spread: float = 0.0

    def __post_init__(self):
        if self.action not in ACTIONS:
            raise UserError(f"design.action must be one of {ACTIONS}, got {self.action!r}")
        if self.scale not in SCALES:
            raise UserError(f"design.scale must be one of {SCALES}, got {self.scale!r}")
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise UserError(f"design.horizon must be an integer >= 1, got {self.horizon!r}")
        if not (isinstance(self.execute, int) and 1 <= self.execute <= self.horizon):
            raise UserError(f"design.execute must be an integer in [1, horizon = {self.horizon}]"
                            f", got {self.execute!r}")
        if not (isinstance(self.basis, int) and 0 <= self.basis <= self.horizon):
            raise UserError(f"design.basis must be an integer in [0, horizon = {self.horizon}]"
                            f", got {self.basis!r}")
        if self.ensemble is not None and not (np.isfinite(self.ensemble)
                                              and self.ensemble >= 0):
            raise UserError(f"design.ensemble must be None or a rate m >= 0, got "
                            f"{self.ensemble!r}")
        if not self.feedback and self.action == "change":
            raise UserError("design.feedback=False needs setpoint actions: changes applied "
                            "without seeing the current gaze drift without bound")
        if not (np.isfinite(self.servo_omega) and self.servo_omega > 0):
            raise UserError(f"design.servo_omega must be a frequency > 0 rad/s, got "
                            f"{self.servo_omega!r}")
        if not (isinstance(self.servo_lead, int)
                and 0 <= self.servo_lead <= self.horizon - self.execute):
            raise UserError(f"design.servo_lead must be an integer in [0, horizon - execute = "
                            f"{self.horizon - self.execute}], got {self.servo_lead!r}")
        if not self.asinh_scale > 0:
            raise UserError(f"design.asinh_scale must be > 0 rad, got {self.asinh_scale!r}")
        if self.shifts not in (1, 2):
            raise UserError(f"design.shifts must be 1 or 2, got {self.shifts!r}")
        if self.replan not in REPLANS:
            raise UserError(f"design.replan must be one of {REPLANS}, got {self.replan!r}")
        if not (np.isfinite(self.micro_motion) and self.micro_motion >= 0):
            raise UserError(f"design.micro_motion must be a std >= 0 rad, got "
                            f"{self.micro_motion!r}")
        if not (self.shift_t0_s > 0 and self.shift_k_s_per_rad >= 0):
            raise UserError(f"design.shift_t0_s must be > 0 s and shift_k_s_per_rad >= 0 s/rad, "
                            f"got {self.shift_t0_s!r}, {self.shift_k_s_per_rad!r}")
        if self.start_velocity and self.feedback:
            raise UserError("design.start_velocity is an open-loop cue (feedback=False)")
        if self.continue_start and not (self.action == "shift" and self.start_velocity):
            raise UserError("design.continue_start continues a shift under way at the episode's "
                            "start: it needs action='shift' and the start_velocity cue")
        if not (np.isfinite(self.landing_mode_radius) and self.landing_mode_radius >= 0):
            raise UserError(f"design.landing_mode_radius must be a distance >= 0 rad, got "
                            f"{self.landing_mode_radius!r}")
        if not (np.isfinite(self.landing_vote) and 0 <= self.landing_vote <= 1):
            raise UserError(f"design.landing_vote must be a share in [0, 1], got "
                            f"{self.landing_vote!r}")
        if not (isinstance(self.sampled_vote, int) and self.sampled_vote >= 0):
            raise UserError(f"design.sampled_vote must be a number of samples >= 0, got "
                            f"{self.sampled_vote!r}")
        if self.sampled_vote and self.landing_vote:
            raise UserError("design.sampled_vote draws the vote's share per episode: it "
                            "replaces design.landing_vote (set one of them)")
        if self.vote_pool and not self.sampled_vote:
            raise UserError("design.vote_pool pools the votes that design.sampled_vote compares "
                            "with its drawn share: set design.sampled_vote too")
        if self.medoid and (self.landing_vote or self.sampled_vote or self.shifts != 2):
            raise UserError("design.medoid picks one of the samples' two-shift plans: it needs "
                            "shifts=2 and replaces design.landing_vote and design.sampled_vote")
        if (self.landing_vote or self.sampled_vote) and self.landing_mode_radius:
            raise UserError("design.landing_vote and design.landing_mode_radius are two ways of "
                            "choosing the first landing: set one of them")
        if not (np.isfinite(self.onset_memory) and 0 <= self.onset_memory < 1):
            raise UserError(f"design.onset_memory must be a share in [0, 1), got "
                            f"{self.onset_memory!r}")
        if self.onset_memory and not (self.action == "shift" and self.replan == "frame"):
            raise UserError("design.onset_memory averages the onsets of plans re-made every "
                            "frame: it needs action='shift' and replan='frame'")
        if not (np.isfinite(self.onset_threshold) and 0 <= self.onset_threshold <= 1):
            raise UserError(f"design.onset_threshold must be a probability in [0, 1] (0: off), "
                            f"got {self.onset_threshold!r}")
        if self.onset_threshold and self.action != "shift":
            raise UserError("design.onset_threshold times the first of the planned shifts: it "
                            "needs action='shift'")
        if not (np.isfinite(self.onset_spread) and 0 <= self.onset_spread
                and self.onset_spread <= min(self.onset_threshold, 1 - self.onset_threshold)):
            raise UserError(f"design.onset_spread must be in [0, min(θ, 1 − θ)] for "
                            f"onset_threshold θ = {self.onset_threshold!r} (the drawn "
                            f"thresholds stay probabilities), got {self.onset_spread!r}")
        if self.onset_from_plan and not self.onset_threshold:
            raise UserError("design.onset_from_plan aligns the plan with the onset energy's "
                            "crossing: set design.onset_threshold too")
        if self.end_in_flight and self.action != "shift":
            raise UserError("design.end_in_flight is a way of executing shifts: it needs "
                            "action='shift'")
        if self.action == "shift" and (self.feedback or self.horizon != 1 or self.basis
                                       or self.ensemble is not None or self.servo_lead):
            raise UserError("design.action='shift' plans whole shifts open loop: it needs "
                            "feedback=False, horizon=1, basis=0, no ensemble and no servo_lead")

    @classmethod
    def from_config(cls, config) -> GazeDesign:
        """From a config section (a dict or `ml_collections.ConfigDict`); `ensemble` < 0 or
        None = off (ConfigDicts cannot hold a None that later becomes a float)."""
        d = dict(config)
        if d.get("ensemble") is not None and d["ensemble"] < 0:
            d["ensemble"] = None
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise UserError(f"design: unknown field(s) {sorted(unknown)}")
        return cls(**d)

    @property
    def env_kind(self) -> str:
        """What the env receives per step: `"change"` or a world `"setpoint"`."""
        return "change" if self.action == "change" else "setpoint"

    @property
    def act_dim(self) -> int:
        if self.action == "shift":
            return shifts.act_dim(self.shifts)
        return 2 * (self.basis or self.horizon)

    @property
    def layout(self) -> ObservationLayout:
        """The frame observation this design's policy sees (its cues)."""
        return ObservationLayout(time_to_go=self.time_to_go, speaking=self.speaking,
                                 speech_age=self.speech_age, faces=self.faces)

    @property
    def timing(self) -> primitives.ShiftTiming:
        """The duration of a shift of the `"shift"` action (s, from its amplitude)."""
        return primitives.ShiftTiming(self.shift_t0_s, self.shift_k_s_per_rad)

    @property
    def num_plans(self) -> int:
        """Chunks kept in the policy's carry: ceil(H / k) with ensembling, else 1."""
        return -(-self.horizon // self.execute) if self.ensemble is not None else 1

    def training_record(self) -> dict:
        """The fields that shape what the agent learns (`TRAINING_FIELDS`, and those of
        `NEW_TRAINING_FIELDS` that differ from their defaults)."""
        return {**{k: getattr(self, k) for k in TRAINING_FIELDS}, **_changed(
            self, NEW_TRAINING_FIELDS)}

    def execution_record(self) -> dict:
        """How its plans are executed (`EXECUTION_FIELDS`, and those of
        `NEW_EXECUTION_FIELDS` that differ from their defaults)."""
        return {**{k: getattr(self, k) for k in EXECUTION_FIELDS}, **_changed(
            self, NEW_EXECUTION_FIELDS)}

    def describe(self) -> str:
        """What the design is, in words (e.g. for a table's legend)."""
        if self.action == "shift":
            return self._describe_shift()
        what = {"change": "per-frame change of gaze", "setpoint": "absolute setpoints",
                "goal_offset": "setpoints relative to the goal"}[self.action]
        if self.horizon > 1:
            what += f", chunks of {self.horizon} ({self.execute} executed per plan"
            what += (f", overlapping plans ensembled, m = {self.ensemble:g})"
                     if self.ensemble is not None else ")")
            if self.basis:
                what += f" as {self.basis} DCT coefficients per axis"
        if self.scale == "asinh":
            what += f", asinh-scaled ({self.asinh_scale:g} rad knee)"
        cues = [c for c, on in (("time to go", self.time_to_go), ("speech", self.speaking))
                if on]
        what += "; cues: " + (", ".join(cues) if cues else "none")
        if not self.feedback:
            what += "; open loop"
        what += f"; servo ω = {self.servo_omega:g} rad/s"
        return what + (f", lead {self.servo_lead}" if self.servo_lead else "")

    def _describe_shift(self) -> str:
        what = ("decisive shifts: the onset of one shift to the goal" if self.shifts == 1 else
                "decisive shifts: onsets of up to two shifts and where the first lands "
                f"(asinh-scaled, {self.asinh_scale:g} rad knee)")
        what += (f", minimum-jerk over {self.shift_t0_s:g} s + {self.shift_k_s_per_rad:g} s/rad")
        cues = [c for c, on in (("time to go", self.time_to_go), ("speech", self.speaking),
                                ("speech age", self.speech_age),
                                ("start velocity", self.start_velocity),
                                ("faces", self.faces)) if on]
        what += "; cues: " + (", ".join(cues) if cues else "none") + "; open loop"
        what += ("; re-planned every frame until launched" if self.replan == "frame" else
                 "; re-planned on events (speech change, landing) until launched")
        if self.micro_motion:
            what += f"; micro-motion {self.micro_motion:g} rad"
        if self.continue_start:
            what += "; a shift under way at the start continued"
        if self.end_in_flight:
            what += "; a late last shift passes the goal in flight"
        if self.landing_mode_radius:
            what += (f"; the landing the mean of the samples' within "
                     f"{self.landing_mode_radius:g} rad of the medoid's" if self.medoid else
                     f"; the landing's mode (radius {self.landing_mode_radius:g} rad)")
        if self.landing_vote:
            what += f"; two shifts when {self.landing_vote:g} of the samples vote for them"
        if self.sampled_vote:
            what += (f"; one shift or two drawn as the samples"
                     f"{' of every frame so far' if self.vote_pool else ''} vote, the mean of "
                     f"the {self.sampled_vote} best of the winner")
        if self.medoid:
            what += "; the plan the sample whose path lies nearest the samples' mean path"
        if self.onset_memory:
            what += (f"; onsets averaged over the re-plans (memory {self.onset_memory:g} per "
                     "frame)")
        if self.onset_threshold:
            what += ("; the first shift launched when the crossing-frame energy's P(half-way "
                     f"by then) reaches {self.onset_threshold:g}")
            if self.onset_spread:
                what += f" ± {self.onset_spread:g} (drawn per episode)"
            if self.onset_from_plan:
                what += ", half-way on the plan's own path"
        return what + f"; servo ω = {self.servo_omega:g} rad/s"


def _changed(design: GazeDesign, names) -> dict:
    defaults = GazeDesign()
    return {k: getattr(design, k) for k in names if getattr(design, k) != getattr(defaults, k)}


PAPER_PROTOCOL = GazeDesign()  # the paper: per-frame change, one step, no cues


def chunk_targets(design: GazeDesign, eps: Episodes) -> np.ndarray:
    """`[E, 49, H, 2]` env-unit targets (rad): at frame k the actions of steps k … k+H−1 (the
    gaze of frames k+1 … k+H, as changes, setpoints or goal offsets), padded past frame 49
    with "stay" (change 0, setpoint G[49], goal offset 0)."""
    fac = np.asarray(eps.fac, np.float64)
    steps = fac.shape[1] - 1
    j = np.arange(steps)[:, None] + np.arange(design.horizon)[None]  # [49, H] step indices
    nxt = fac[:, np.minimum(j + 1, steps)]                              # gaze after step j
    if design.action == "change":
        cur = fac[:, np.minimum(j, steps)]
        return np.where((j < steps)[None, ..., None], nxt - cur, 0.0)
    if design.action == "setpoint":
        return nxt
    return nxt - fac[:, -1][:, None, None]


def dct_basis(horizon: int, size: int) -> np.ndarray:
    """`[size, horizon]`: the first `size` rows of the orthonormal DCT-II matrix
    (row m: sqrt((1 + [m > 0]) / H) cos(π m (2t + 1) / 2H))."""
    t = np.arange(horizon)
    m = np.arange(size)[:, None]
    c = np.sqrt((1.0 + (m > 0)) / horizon) * np.cos(np.pi * m * (2 * t + 1) / (2 * horizon))
    return c.astype(np.float64)


def scale(design: GazeDesign, a, xp=np):
    """Env units (rad) → the scaled units (`design.scale`); any shape, numpy or jax."""
    if design.scale == "linear":
        return a
    s = design.asinh_scale
    return s * xp.arcsinh(a / s)


def unscale(design: GazeDesign, u, xp=np):
    """Inverse of `scale`."""
    if design.scale == "linear":
        return u
    s = design.asinh_scale
    return s * xp.sinh(u / s)


def encode(design: GazeDesign, a, xp=np):
    """Env-unit chunks `[..., H, 2]` (rad) → the agent's actions `[..., act_dim]`: scaled,
    then (with `basis`) projected on the first M DCT coefficients per axis."""
    u = scale(design, a, xp)
    if design.basis:
        c = xp.asarray(dct_basis(design.horizon, design.basis), u.dtype)
        u = xp.einsum("mh,...ha->...ma", c, u)
    return u.reshape(u.shape[:-2] + (-1,))


def decode(design: GazeDesign, u, goal=None, xp=np):
    """The agent's output `u [..., act_dim]` → env-unit actions `[..., H, 2]`: changes or world
    setpoints (rad). `goal [..., 2]` (the episode's) is needed for `goal_offset`."""
    if design.basis:
        c = xp.asarray(dct_basis(design.horizon, design.basis), u.dtype)
        u = xp.einsum("mh,...ma->...ha", c, u.reshape(u.shape[:-1] + (design.basis, 2)))
    else:
        u = u.reshape(u.shape[:-1] + (design.horizon, 2))
    a = unscale(design, u, xp)
    if design.action == "goal_offset":
        if goal is None:
            raise ValueError("decoding a goal offset needs the episode's goal")
        a = a + goal[..., None, :]
    return a


def training_data(design: GazeDesign, eps: Episodes):
    """`(pairs, env_actions)`: the agent's training pairs `{"observation": [N, 2 D],
    "action": [N, 2H]}` (float32, N = E · 49, D = `design.layout.dim`, actions encoded) and
    the per-step env-unit actions `[N·H, 2]` (changes or world setpoints) the env's action
    bounds are fitted on."""
    layout = design.layout
    frame = episode_observations(eps, layout)
    if design.action == "shift":
        return _shift_training_data(design, eps, frame)
    if not design.feedback:  # the start gaze, zero velocity on every frame (as the env shows)
        frame = frame.copy()
        frame[..., layout.slice("gaze")] = eps.fac[:, :1]
        frame[..., layout.slice("velocity")] = eps.vel[:, :1] if design.start_velocity else 0.0
    obs = stack_history(frame)[:, :-1]
    targets = chunk_targets(design, eps)                       # [E, 49, H, 2]
    act = encode(design, targets)                              # [E, 49, act_dim]
    if design.basis:  # what the agent can represent: the smooth part of each chunk
        goal = np.asarray(eps.fac[:, -1], np.float64)[:, None]          # [E, 1, 2]
        targets = decode(design, act, goal) - (goal[..., None, :]
                                               if design.action == "goal_offset" else 0.0)
    env = targets + (eps.fac[:, -1][:, None, None] if design.action == "goal_offset" else 0.0)
    pairs = {"observation": obs.reshape(-1, obs.shape[-1]).astype(np.float32),
             "action": act.reshape(-1, design.act_dim).astype(np.float32)}
    return pairs, env.reshape(-1, 2).astype(np.float32)


def _shift_training_data(design: GazeDesign, eps: Episodes, frame: np.ndarray):
    """`training_data` of the `"shift"` action: open-loop observations, the human's plan
    seen from every frame (`shifts.targets`), and the human's gaze as the env's setpoint range."""
    layout = design.layout
    frame = frame.copy()
    frame[..., layout.slice("gaze")] = eps.fac[:, :1]
    frame[..., layout.slice("velocity")] = eps.vel[:, :1] if design.start_velocity else 0.0
    obs = stack_history(frame)[:, :-1]
    act = shifts.encode(shifts.targets(eps.fac, eps.fps, design.shifts), design.asinh_scale)
    pairs = {"observation": obs.reshape(-1, obs.shape[-1]).astype(np.float32),
             "action": act.reshape(-1, design.act_dim).astype(np.float32)}
    return pairs, np.asarray(eps.fac, np.float32).reshape(-1, 2)
