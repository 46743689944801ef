"""How a trained agent acts on the gaze task under a design: the batch policy the rollouts run.

`design_policy(design, agent, state)` plans `agent.act(history) → decode` chunks of H steps,
executes `design.execute` of them per plan (temporal ensembling with `design.ensemble`) and hands
the env one step's change or world setpoint (rad). The paper's design (H = k = 1, change, linear)
is `rollout.agent_policy` itself.

IBC inference options it honours: `inference.warm_start` starts each re-plan's chains around the
previous plan advanced by `execute` steps (`rollout.shift_plan`), the first plan cold;
`inference.coherence` prefers, among the samples, the plan nearest that one; `inference.average`
= m > 1 makes a plan the (weighted) mean of its m best samples, decoded (rad) first.

`shift_policy(design, agent, state, fps, onset_model=None)` runs the `"shift"` action
(`ibc_jax.tasks.gaze.shifts`): decisive minimum-jerk shifts whose onsets (and, with two, the
first landing) the agent plans, the rest of the time a fixation; with `design.onset_threshold`
the first onset comes from `onset_model` instead (`ibc_jax.tasks.gaze.onset`; the docstring of
`shift_policy`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ibc_jax import rollout
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import metrics, onset, primitives, shifts
from ibc_jax.tasks.gaze.design import GazeDesign, decode, encode
from ibc_jax.tasks.gaze.observation import HISTORY


def design_policy(design: GazeDesign, agent, agent_state, fps: float | None = None,
                  onset_model: onset.OnsetModel | None = None) -> rollout.Policy:
    """The batch policy of a trained `IBCAgent` / `MSEAgent` under `design` (module doc);
    `fps` (the episodes' frame rate) is needed by the `"shift"` action's shift durations,
    `onset_model` (`onset.fit` on the same training episodes) by `design.onset_threshold`."""
    if design.action == "shift":
        if fps is None:
            raise UserError("design.action='shift' needs the episodes' frame rate (fps)")
        return shift_policy(design, agent, agent_state, fps, onset_model)
    if design.horizon == 1 and design.action == "change" and design.scale == "linear":
        return rollout.agent_policy(agent, agent_state)
    layout = design.layout
    inference = getattr(agent.config, "inference", None)
    average = inference is not None and inference.average > 1

    def decoded(hist, key, goal, previous=None):
        if not average:
            kwargs = {} if previous is None else {"previous": previous}  # MSE: no carry
            return decode(design, agent.act(agent_state, hist, key, **kwargs), goal, xp=jnp)
        # The mean of the best plans in env units (rad), not in the agent's scaled units:
        # under the asinh scale a mean of scaled offsets is pulled towards the goal.
        best, w = agent.best_actions(agent_state, hist, key, previous=previous)  # [E, m, ·]
        plans = decode(design, best, goal[..., None, :], xp=jnp)                 # [E, m, H, 2]
        return jnp.sum(w[..., None, None] * plans, axis=-3)

    def plan(obs, hist, key):
        return decoded(hist, key, layout.get(obs, "goal"))

    def warm_plan(obs, hist, key, previous):  # previous [E, H, 2] env units → agent units
        goal = layout.get(obs, "goal")
        prev = previous - goal[..., None, :] if design.action == "goal_offset" else previous
        return decoded(hist, key, goal, encode(design, prev, xp=jnp))

    warm = inference is not None and (inference.warm_start is not None
                                      or inference.coherence > 0)
    return rollout.chunk_policy(plan, design.horizon, design.execute, design.num_plans,
                                design.ensemble, warm_plan if warm else None,
                                lead=design.servo_lead)


# Below this distance (rad) from the goal a fixation needs no shift; the last shift lands on the
# goal itself.
AT_GOAL = 0.005
# An intermediate landing this close (rad) to the goal is the goal: the plan is one shift.
SNAP = 0.05
# `design.continue_start`: a shift under way at frame 0 is continued when the plan's first onset
# is due within this many frames (the plan's onset of a shift already begun is ≈ 0, and a mean
# of samples rounds it up).
CONTINUE_WITHIN = 2.0
# ... and when the head moves at frame 0 faster than this (rad/s, the I-VT threshold: mid-shift).
CONTINUE_SPEED = metrics.SHIFT_SPEED
# `design.end_in_flight`: the least phase of its duration at which a shift may pass the goal on
# frame 49 (its landing at most 1 / m(0.5) = 2× as far as the goal).
IN_FLIGHT_PHASE = 0.5


def mode_landing(landings, weights, radius: float, centre=None):
    """`[E, 2]` the weighted mean of the landings `[E, m, 2]` (rad, best sample first) within
    `radius` rad of the best one's (or of `centre [E, 2]`): the mode's landing, where a mean
    over all samples would fall between two faces or, with landings on either side, on the goal
    itself."""
    centre = landings[:, 0] if centre is None else centre
    near = jnp.linalg.norm(landings - centre[:, None], axis=-1) <= radius             # [E, m]
    w = jnp.where(near, weights, 0.0)
    return jnp.sum(w[..., None] * landings, -2) / jnp.sum(w, -1, keepdims=True)


def two_shift_weight(samples, weights):
    """`[E]` the weight `[E, m]` carried by the samples `[E, m, 4]` (env units: Δ1, L1 − goal,
    Δ2) whose first landing lies farther than `SNAP` from the goal: the vote for two shifts."""
    far = jnp.linalg.norm(samples[..., 1:3], axis=-1) > SNAP
    return jnp.sum(jnp.where(far, weights, 0.0), -1)


def vote_plan(samples, weights, share, best: int = 0, votes=None):
    """`[E, 4]` a plan from the samples `[E, m, 4]` (env units: Δ1, L1 − goal, Δ2; best first)
    with weights `[E, m]` (summing to 1): the weighted mean of those whose first landing lies
    farther than `SNAP` from the goal (two shifts) when the votes for two shifts (`votes [E]`;
    default: these samples', `two_shift_weight`) reach `share` (scalar or `[E]`), else of the
    others (one shift); `best` > 0: of the `best` first of the winning kind only. A mean over
    both kinds would average an onset of the first of two shifts with one of a single shift and
    pull an intermediate landing onto the goal."""
    far = jnp.linalg.norm(samples[..., 1:3], axis=-1) > SNAP                           # [E, m]
    votes = two_shift_weight(samples, weights) if votes is None else votes
    two = votes >= share                                                               # [E]
    won = far == two[:, None]
    if best:
        won = won & (jnp.cumsum(won, -1) <= best)
    w = jnp.where(won, weights, 0.0)
    return jnp.sum(w[..., None] * samples, -2) / jnp.sum(w, -1, keepdims=True)


def plan_path(pos, goal, mid, on1, on2, frames, t):
    """`[..., T, 2]` a plan's path over the frames `t [T]` from `pos` (`pos`, `goal`, `mid`
    `[..., 2]` rad, `on1`, `on2` `[...]` frames, all broadcast together): one shift to `goal`
    from frame `on1`, or, with the first landing `mid` farther than `SNAP` from the goal, one to
    `mid` from `on1` and one to the goal from `on2` (at the earliest when the first lands);
    each of `frames(amplitude)` frames, as `shift_policy` executes a plan."""
    two = jnp.linalg.norm(mid - goal, axis=-1) > SNAP
    first = jnp.where(two[..., None], mid, goal)
    d1 = jnp.maximum(frames(jnp.linalg.norm(first - pos, axis=-1)), 1.0)
    on2 = jnp.maximum(on2, on1 + d1)
    d2 = jnp.maximum(frames(jnp.linalg.norm(goal - mid, axis=-1)), 1.0)
    leg1 = primitives.shift_position(pos[..., None, :], first[..., None, :], on1[..., None],
                                     d1[..., None], t, jnp)
    leg2 = primitives.shift_position(mid[..., None, :], goal[..., None, :], on2[..., None],
                                     d2[..., None], t, jnp)
    return jnp.where((two[..., None] & (t >= on2[..., None]))[..., None], leg2, leg1)


def medoid_plan(samples, weights, pos, goal, k, frames):
    """`[E, 4]` the sample `[E, m, 4]` (env units: Δ1, L1 − goal, Δ2) whose path — from `pos
    [E, 2]` at frame `k`, one shift to the goal or two by way of L1 when L1 lies farther than
    `SNAP` from it, each of `frames(amplitude)` frames — lies nearest the weighted mean path of
    all (`weights [E, m]`, summing to 1) over the frames after `k`: a plan the samples hold,
    at their centre (a fixed path's expected squared error is its distance to the mean plus
    the spread), not a draw nor a mean of plans."""
    t = jnp.arange(shifts.LAST_FRAME + 1, dtype=jnp.float32)                      # [T]
    goal_ = goal[:, None]
    path = plan_path(pos[:, None], goal_, goal_ + samples[..., 1:3], k + samples[..., 0],
                     k + samples[..., 3], frames, t)                              # [E, m, T, 2]
    mean = jnp.sum(weights[..., None, None] * path, 1, keepdims=True)          # [E, 1, T, 2]
    ahead = (t > k)[None, None, :, None]
    dist = jnp.sum(jnp.where(ahead, (path - mean) ** 2, 0.0), (2, 3))          # [E, m]
    pick = jnp.argmin(jnp.where(weights > 0, dist, jnp.inf), -1)
    return jnp.take_along_axis(samples, pick[:, None, None], 1)[:, 0]


def plan_crossing_offset(pos, goal, mid, gap, frames):
    """`[E]` frames from the first onset of a plan to the first frame on which its path covers
    half of `pos` → `goal` (`metrics.crossing_frame`'s rule): one shift to the goal, or, with the
    first landing `mid` farther than `SNAP` from the goal, two by way of it, the second `gap`
    frames after the first's onset (at least when it lands); each of `frames(amplitude)`
    frames. All `[E, 2]` rad but `gap [E]`; `frames(goal − pos) / 2` where the path never
    does."""
    t = jnp.arange(2 * shifts.LAST_FRAME + 2, dtype=jnp.float32)                  # [T]
    path = plan_path(pos, goal, mid, jnp.zeros(gap.shape), gap, frames, t)        # [E, T, 2]
    d = goal - pos
    covered = jnp.einsum("etc,ec->et", path - pos[:, None], d) / jnp.maximum(
        jnp.sum(d * d, -1), 1e-12)[:, None]
    hit = covered >= 0.5
    return jnp.where(hit.any(-1), jnp.argmax(hit, -1).astype(jnp.float32),
                     frames(jnp.linalg.norm(d, axis=-1)) / 2.0)


class ShiftCarry(struct.PyTreeNode):
    """What the shift policy carries, per episode `[E]` (angles rad, times in frames):
    the current movement from `origin [E, 2]` to `landing [E, 2]` starting at step `onset` and
    lasting `duration` frames (a fixation at `landing` once over; `duration` 0 before the first
    shift) with the start velocity `velocity [E, 2]` (rad per frame; zero but for a continued
    shift, `design.continue_start`), `count` shifts made (2 = the one to the goal made), the
    `plan [E, 4]` (absolute onsets T1, T2 in frames and the first landing L1, world rad), the
    share of the samples' weight that votes for two shifts (`vote [E]`, `design.landing_vote`
    or, with `design.sampled_vote`, drawn once per episode from U(0, 1)), the votes for two
    shifts summed over the frames so far (`votes [E]`, for `design.vote_pool`), the frames the
    first shift was launched after the plan's T1 (`delay [E]`, for `design.onset_threshold`:
    the plan's T2 moves with it), the episode's onset threshold (`threshold [E]`,
    `design.onset_threshold`, drawn with `design.onset_spread`) and the frame `k` (scalar)."""

    origin: jnp.ndarray
    landing: jnp.ndarray
    onset: jnp.ndarray
    duration: jnp.ndarray
    velocity: jnp.ndarray
    count: jnp.ndarray
    plan: jnp.ndarray
    vote: jnp.ndarray
    votes: jnp.ndarray
    delay: jnp.ndarray
    threshold: jnp.ndarray
    k: jnp.ndarray


def shift_policy(design: GazeDesign, agent, agent_state, fps: float,
                 onset_model: onset.OnsetModel | None = None) -> rollout.Policy:
    """Decisive shifts (`design.action == "shift"`), a batch policy for the env's `"setpoint"`
    actions.

    Each frame k the agent's plan is decoded (`shifts.decode`: onsets relative to k, the first
    landing relative to the goal) and, when re-planning is due (`design.replan`: every frame, or
    on the first frame, a change of the speaking cue between the two frames of the history and
    the frame a shift lands), becomes the carried plan of absolute onsets. While the head is not
    moving, a shift is launched at frame k when the plan's onset for the next shift is ≤ k, or
    when the goal could not be reached by frame 49 any later (its duration D: k + D ≥ 49); it
    goes to the goal, or, with `design.shifts = 2` and as the first shift, to the planned
    landing L1 when L1 is more than `SNAP` from the goal and both shifts fit before frame 49. A
    launched shift is executed to its end without re-planning: the setpoint of frame k + 1 is
    `primitives.shift_position(origin, landing, onset, D, k + 1)`, D = the design's timing of
    its amplitude in whole frames, plus N(0, micro_motion²) per axis. No shift is launched
    within `AT_GOAL` of the goal. With `design.continue_start`, a head moving at frame 0 faster
    than the I-VT threshold (`metrics.SHIFT_SPEED`) towards the first shift's landing, whose plan
    has that shift due within `CONTINUE_WITHIN` frames, launches it at frame 0 with the start
    velocity (`primitives.continuation`, duration `primitives.continuation_frames`). With
    `design.end_in_flight`, the shift to the goal whose planned onset lies after its from-rest
    deadline (49 − D) and before frame 49 is held past the deadline — at most until waiting a
    frame more would leave less than `IN_FLIGHT_PHASE` of D — and launched then as a shift of
    duration D that passes the goal at frame 49 in flight (`primitives.in_flight_landing`), as the
    human's head does when an episode ends mid-shift; a shift launched after its deadline for any
    reason flies the same way, and a first shift to L1 needs only the time for the second to pass
    the goal at `IN_FLIGHT_PHASE` of its duration. With `inference.average` = m > 1 the plan is
    the mean of the agent's m best samples, decoded first; with `design.landing_mode_radius`
    r > 0 the first landing is the mean of those within r of the best sample's
    (`mode_landing`); with `design.landing_vote` q > 0 the samples first vote on one shift or
    two (`vote_plan`), with `design.sampled_vote` m' > 0 against a share drawn once per episode
    (two shifts as often as the samples' weight says), the plan the mean of the m' best samples
    of the winning kind; with `design.vote_pool` too, the share drawn is compared with the mean
    vote over the frames so far (every frame's samples pooled), not with the frame's own; with
    `design.medoid` the plan is the sample whose path lies nearest the samples' mean path
    (`medoid_plan`), its first landing, with `design.landing_mode_radius` r too, the mean of
    those within r of its own; with `design.onset_memory` μ the carried onsets are the
    exponential average μ · carried + (1 − μ) · new over the frames' plans; with
    `design.onset_threshold` θ > 0 the first shift is due on the first frame k with
    P(crossing ≤ k + D/2 | the observation at k) ≥ θ under `onset_model` (`onset.launch_due`,
    D the duration of a shift to the goal), not when the plan's T1 is, and the second onset is
    the plan's T2 moved by as many frames as the first launch came after T1; with
    `design.onset_from_plan` too, D/2 is replaced by the frames from T1 to the plan's own
    half-way crossing (`plan_crossing_offset`: by way of L1 for a two-shift plan that still
    fits); with
    `design.onset_spread` w, θ is drawn once per episode from U(θ − w, θ + w)."""
    layout = design.layout
    dim = layout.dim
    inference = getattr(agent.config, "inference", None)
    average = inference is not None and inference.average > 1
    timing = design.timing
    last = float(shifts.LAST_FRAME)

    def frames(amplitude):
        return jnp.ceil(timing.frames(amplitude, fps, xp=jnp))

    gated = design.onset_threshold > 0
    if gated and onset_model is None:
        raise UserError("design.onset_threshold times the first shift with an onset model: "
                        "pass onset_model (ibc_jax.tasks.gaze.onset.fit on the training "
                        "episodes)")
    voting = design.shifts == 2 and (design.landing_vote > 0 or design.sampled_vote > 0)

    def predict(hist, key, c, goal):
        """`[E, 4]` the plan in env units (Δ1, L1 − goal, Δ2; zeros: unused) and `[E]` this
        frame's votes for two shifts (zeros without a vote)."""
        votes = jnp.zeros(c.vote.shape)
        if average:
            best, w = agent.best_actions(agent_state, hist, key)
            samples = shifts.decode(best, design.asinh_scale, xp=jnp)         # [E, m, A]
            raw = jnp.sum(w[..., None] * samples, -2)
            if design.medoid and design.shifts == 2:
                raw = medoid_plan(samples, w, c.landing, goal, c.k.astype(jnp.float32), frames)
            if voting:
                votes = two_shift_weight(samples, w)
                pooled = (c.votes + votes) / (c.k + 1.0) if design.vote_pool else votes
                raw = vote_plan(samples, w, c.vote, design.sampled_vote, votes=pooled)
            if design.shifts == 2 and design.landing_mode_radius > 0:
                # With the medoid, the mean landing of the samples near the medoid's.
                centre = raw[:, 1:3] if design.medoid else None
                raw = raw.at[:, 1:3].set(mode_landing(samples[..., 1:3], w,
                                                      design.landing_mode_radius, centre))
        else:
            raw = shifts.decode(agent.act(agent_state, hist, key), design.asinh_scale, xp=jnp)
        if design.shifts == 1:
            return jnp.concatenate([raw, jnp.zeros(raw.shape[:-1] + (2,)),
                                    jnp.full(raw.shape[:-1] + (1,), shifts.NONE_ONSET)],
                                   -1), votes
        return raw, votes

    def init(key, obs, hist):
        start = layout.get(obs, "gaze")                       # open loop: the episode's start
        e = start.shape[0]
        return ShiftCarry(origin=start, landing=start, onset=jnp.zeros(e),
                          duration=jnp.zeros(e), velocity=jnp.zeros((e, 2)),
                          count=jnp.zeros(e, jnp.int32),
                          plan=jnp.full((e, 4), shifts.NONE_ONSET),
                          vote=(jax.random.uniform(key, (e,)) if design.sampled_vote else
                                jnp.full((e,), design.landing_vote)),
                          votes=jnp.zeros(e), delay=jnp.zeros(e),
                          threshold=design.onset_threshold + design.onset_spread
                          * jax.random.uniform(jax.random.fold_in(key, 1), (e,), minval=-1.0),
                          k=jnp.zeros((), jnp.int32))

    def act(c: ShiftCarry, obs, hist, key):
        k_plan, k_noise = jax.random.split(key)
        kf = c.k.astype(jnp.float32)
        goal = layout.get(obs, "goal")
        raw, votes = predict(hist, k_plan, c, goal)
        new = jnp.concatenate([kf + raw[:, :1], goal + raw[:, 1:3], kf + raw[:, 3:]], -1)
        if design.onset_memory:
            # Every frame's plan aims at the same absolute onsets: average them over frames.
            mu = design.onset_memory
            onsets = mu * c.plan[:, 0::3] + (1.0 - mu) * new[:, 0::3]         # T1, T2
            new = jnp.where(c.k == 0, new, new.at[:, 0::3].set(onsets))
        end = c.onset + c.duration
        landed = (c.count > 0) & (kf == end)
        if design.replan == "frame":
            replan = jnp.ones_like(landed)
        else:
            spoken = layout.get(hist[:, (HISTORY - 1) * dim:], "speaking")
            before = layout.get(hist[:, (HISTORY - 2) * dim:(HISTORY - 1) * dim], "speaking")
            replan = (c.k == 0) | landed | jnp.any(spoken != before, axis=-1)
        plan = jnp.where(replan[:, None], new, c.plan)
        moving = kf < end
        pos = c.landing
        to_goal = jnp.linalg.norm(goal - pos, axis=-1)
        d_goal = frames(to_goal)
        mid = plan[:, 1:3]
        d_mid = frames(jnp.linalg.norm(mid - pos, axis=-1))
        d_back = frames(jnp.linalg.norm(goal - mid, axis=-1))
        # Both shifts must fit before frame 49; ending in flight, the second may pass the goal
        # there from half its duration on.
        back = IN_FLIGHT_PHASE * d_back if design.end_in_flight else d_back
        use_mid = ((c.count == 0) & (design.shifts == 2)
                   & (jnp.linalg.norm(mid - goal, axis=-1) > SNAP)
                   & (kf + d_mid + back <= last))
        if gated:  # when from the onset energy; the plan's T2 keeps its distance to the first
            # The path a launch now would make: two shifts only where both still fit.
            half = (plan_crossing_offset(pos, goal, jnp.where(use_mid[:, None], mid, goal),
                                         plan[:, 3] - plan[:, 0], frames)
                    if design.onset_from_plan else d_goal / 2.0)
            first_due = onset.launch_due(onset.log_probs(onset_model, hist), kf, half,
                                         c.threshold)
            # Not yet due: "next frame", so that a shift the energy has not called by its
            # from-rest deadline is held and ends in flight (`end_in_flight`) as when the plan's
            # onset lies late in the episode.
            first = jnp.where(first_due, kf, kf + 1.0)
            onset_next = jnp.where(c.count == 0, first, plan[:, 3] + c.delay)
        else:
            onset_next = jnp.where(c.count == 0, plan[:, 0], plan[:, 3])
        due = onset_next <= kf
        deadline = kf + d_goal >= last
        if design.end_in_flight:  # hold a shift planned to be under way on frame 49
            hold = ((onset_next > kf) & (onset_next < last)
                    & ((last - kf - 1.0) >= IN_FLIGHT_PHASE * d_goal))
            deadline = deadline & ~hold
        use_mid = use_mid & ~deadline
        target = jnp.where(use_mid[:, None], mid, goal)
        duration = jnp.where(use_mid, d_mid, d_goal)
        if design.continue_start:
            # Open loop with the start_velocity cue, the velocity field is the episode's start
            # velocity on every frame (rad/s).
            v0 = layout.get(obs, "velocity") / fps
            toward = jnp.sum(v0 * (target - pos), -1) > 0
            under_way = ((c.k == 0) & (jnp.linalg.norm(v0, axis=-1) * fps > CONTINUE_SPEED)
                         & toward & (plan[:, 0] <= CONTINUE_WITHIN))
            due = due | under_way
            velocity = jnp.where(under_way[:, None], v0, 0.0)
            duration = jnp.where(under_way, primitives.continuation_frames(
                pos, target, v0, duration, xp=jnp), duration)
        else:
            velocity = jnp.zeros_like(pos)
        launch = (~moving) & (c.count < 2) & (to_goal > AT_GOAL) & (due | deadline)
        if design.end_in_flight:  # a shift to the goal after its deadline passes it in flight
            late = (~use_mid) & (kf + duration > last)
            phase = jnp.clip((last - kf) / jnp.maximum(duration, 1.0), IN_FLIGHT_PHASE, 1.0)
            target = jnp.where(late[:, None], primitives.in_flight_landing(pos, goal, phase,
                                                                           xp=jnp), target)
            duration = jnp.where(late, (last - kf) / phase, duration)
        c = c.replace(
            origin=jnp.where(launch[:, None], pos, c.origin),
            landing=jnp.where(launch[:, None], target, c.landing),
            onset=jnp.where(launch, kf, c.onset),
            duration=jnp.where(launch, duration, c.duration),
            velocity=jnp.where(launch[:, None], velocity, c.velocity),
            count=jnp.where(launch, jnp.where(use_mid, 1, 2), c.count), plan=plan,
            votes=c.votes + votes,
            delay=jnp.where(launch & (c.count == 0), kf - plan[:, 0], c.delay))
        setpoint = primitives.shift_position(c.origin, c.landing, c.onset,
                                             jnp.maximum(c.duration, 1.0), kf + 1.0, jnp,
                                             start_velocity=c.velocity)
        if design.micro_motion:
            setpoint = setpoint + design.micro_motion * jax.random.normal(k_noise,
                                                                          setpoint.shape)
        return setpoint, c.replace(k=c.k + 1)

    return rollout.Policy(init=init, act=act)
