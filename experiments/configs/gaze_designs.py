"""The gaze policy designs, composed from named parts (docs/gaze_study.md).

A design = action representation × cues × sampler × inference × execution, each part a small
named preset below; `DESIGNS` names the ones the project runs (`--config.task.designs=paper,
facilitator`) and `ablations(base)` generates the one-change variants of a design that the
study sweeps (`python -m experiments.gaze.study`).

* `ACTIONS`, `CUES`, `EXECUTIONS`: fields of `ibc_jax.tasks.gaze.design.GazeDesign` (what an
  action means, what the policy sees, how plans are executed);
* `SAMPLERS`: how IBC's counter-examples are drawn in training (dotted overrides of the IBC
  config); `INFERENCES`: how IBC samples its trained energy when it acts.

What a design trains is its action, cues and sampler (and the agent's schedule); inference
and execution only change how its checkpoints act, so designs that differ only there share
their checkpoints (run directories are keyed by what is trained, `experiments.gaze.pipeline`).
"""

from __future__ import annotations

import copy
import dataclasses

from ibc_jax.configs import set_dotted
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze.design import GazeDesign

ACTIONS = {
    "per_frame_change": {},  # the paper's: a = G[k+1] − G[k], one step per plan
    # Setpoints relative to the goal in chunks of 8, asinh-scaled with a 0.02 rad knee.
    "goal_offset_chunks": dict(action="goal_offset", horizon=8, scale="asinh", asinh_scale=0.02),
    "goal_offset_steps": dict(action="goal_offset", scale="asinh", asinh_scale=0.02),
    "setpoint_chunks": dict(action="setpoint", horizon=8),
    "goal_offset_chunks_linear": dict(action="goal_offset", horizon=8),
    # Decisive shifts (ibc_jax/tasks/gaze/shifts.py): the onset of one minimum-jerk shift to the
    # goal; or a plan of up to two, the onsets and where the first lands (asinh, 0.02 rad knee).
    "shift_onset": dict(action="shift", shifts=1, asinh_scale=0.02),
    "shift_plan": dict(action="shift", shifts=2, asinh_scale=0.02),
}
CUES = {
    "none": {},  # the paper's observation, closed loop
    # Time to go and speech per seat; the observation shows the episode's start gaze, not the
    # current one (an open-loop plan of setpoints).
    "time_speech_open_loop": dict(time_to_go=True, speaking=True, feedback=False),
    "time_open_loop": dict(time_to_go=True, feedback=False),
    "open_loop": dict(feedback=False),
    # The same with a causal cue: frames since the speaker last changed inside the episode.
    "time_speech_age_open_loop": dict(time_to_go=True, speaking=True, speech_age=True,
                                      feedback=False),
    # ... and the head's velocity on the episode's first frame (a shift under way at its start).
    "time_speech_age_velocity_open_loop": dict(time_to_go=True, speaking=True, speech_age=True,
                                               start_velocity=True, feedback=False),
    # ... and where each participant's face is, from the goal and from the start.
    "time_speech_age_velocity_faces_open_loop": dict(time_to_go=True, speaking=True,
                                                     speech_age=True, start_velocity=True,
                                                     faces=True, feedback=False),
}
# Short-run Langevin chains: 10 iterations sized like the original 100 (step 1.0, noise 0.3,
# per-step clip 0.5); "near_expert": 16 counter-examples, half of them started at the expert
# action + N(0, 0.02²) (sharper minima); "spread": the same 16, every one started uniformly
# (counter-examples spread over the onsets, as a classifier of the onset sees every frame).
SHORT_RUN = {"langevin.num_iterations": 10, "langevin.stepsize_init": 1.0,
             "langevin.noise_scale": 0.3, "langevin.delta_action_clip": 0.5}
SAMPLERS = {
    "original": {},
    "near_expert": {**SHORT_RUN, "chains.fraction_near_expert": 0.5,
                    "chains.near_expert_std": 0.02, "ibc.num_counter_examples": 16},
    "spread": {**SHORT_RUN, "chains.fraction_near_expert": 0.0, "ibc.num_counter_examples": 16},
}
INFERENCES = {
    "argmin": {},  # the original: the lowest-energy final sample
    # Re-plans prefer the previous plan's mode (energy + 2 · distance), each plan the mean of
    # its 16 best samples, in radians.
    "coherent_mean16": {"inference.coherence": 2.0, "inference.average": 16},
    "mean16": {"inference.average": 16},  # the mean of the 16 best samples, decoded
    # The mean of the 64 best: on the `run` schedule every sample, near the model's posterior
    # mean (for an onset, what a squared error on positions prefers to the mode).
    "mean64": {"inference.average": 64},
}
EXECUTIONS = {
    "every_step": {},  # one step per plan, the stiff servo (ω = 300 rad/s)
    "every_step_soft": dict(servo_omega=20.0),
    "replan4": dict(execute=4),
    "replan4_soft": dict(execute=4, servo_omega=20.0),  # 4 steps per plan, ω = 20 rad/s
    # Shifts (the "shift" actions): the plan re-made every frame until a shift is launched, or
    # only on events (the first frame, a change of speaker, a landing); fixations with 0.003 rad
    # of micro-motion per frame and axis (what the training sessions' fixations carry: 0.0030
    # rad in every cell by shifts.fixation_noise), or still; the stiff servo (ω = 300 rad/s).
    "shift_frame": dict(replan="frame", micro_motion=0.003),
    "shift_event": dict(replan="event", micro_motion=0.003),
    "shift_frame_still": dict(replan="frame"),
    # ... and a shift under way when the episode begins continued with its velocity, not
    # restarted from rest (needs the start-velocity cue).
    "shift_frame_continue": dict(replan="frame", micro_motion=0.003, continue_start=True),
    # ... and, as well, a last shift planned too late to land by frame 49 passes the goal in
    # flight there, as the human's head does when an episode ends mid-shift.
    "shift_frame_flight": dict(replan="frame", micro_motion=0.003, continue_start=True,
                               end_in_flight=True),
    # ... only the end in flight (for cues without the start velocity).
    "shift_frame_end_flight": dict(replan="frame", micro_motion=0.003, end_in_flight=True),
    # ... with the first landing the mean of the averaged samples within 0.15 rad of the best
    # one's (IBC: the mode's landing; a mean of all of them falls between faces).
    "shift_frame_flight_mode": dict(replan="frame", micro_motion=0.003, continue_start=True,
                                    end_in_flight=True, landing_mode_radius=0.15),
    # ... the samples first vote on one shift or two, then the winners' mean is the plan (IBC).
    "shift_frame_flight_vote": dict(replan="frame", micro_motion=0.003, continue_start=True,
                                    end_in_flight=True, landing_vote=0.5),
    # ... the vote against a share drawn per episode (two shifts as often as the samples say),
    # the plan the mean of the 16 best of the winning kind (with the mean64 inference: 64 vote).
    "shift_frame_flight_sampled_vote": dict(replan="frame", micro_motion=0.003,
                                            continue_start=True, end_in_flight=True,
                                            sampled_vote=16),
    # ... the share drawn compared with the mean vote over the frames so far, not the frame's.
    "shift_frame_flight_pooled_vote": dict(replan="frame", micro_motion=0.003,
                                           continue_start=True, end_in_flight=True,
                                           sampled_vote=16, vote_pool=True),
    # ... the plan the sample whose path lies nearest the samples' mean path (§D8's most
    # typical path, from the energy's samples).
    "shift_frame_flight_medoid": dict(replan="frame", micro_motion=0.003, continue_start=True,
                                      end_in_flight=True, medoid=True),
    # ... its first landing the mean of the samples' within 0.15 rad of its own.
    "shift_frame_flight_medoid_mode": dict(replan="frame", micro_motion=0.003,
                                           continue_start=True, end_in_flight=True, medoid=True,
                                           landing_mode_radius=0.15),
    # ... the onsets averaged over the frames' plans (memory μ per frame), not the frame's own.
    # ... the first shift launched when the crossing-frame energy (`onset`) gives P ≥ 0.5 that
    # the human's gaze is half-way by its half-way point; the plan says where and whether two.
    "shift_frame_flight_medoid_mode_timed": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_threshold=0.5),
    # ... the plan placed so that its own path (by way of the first landing) crosses half-way
    # when the energy says.
    "shift_frame_flight_medoid_mode_timed_plan": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_threshold=0.5, onset_from_plan=True),
    # ... the threshold drawn per episode from U(0, 1): the crossing a draw from the energy.
    "shift_frame_flight_medoid_mode_timed_sampled": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_threshold=0.5, onset_spread=0.5),
    # ... a later quantile, 0.6.
    "shift_frame_flight_medoid_mode_timed60": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_threshold=0.6),
    "shift_frame_flight_medoid_mode_memory50": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_memory=0.5),
    "shift_frame_flight_medoid_mode_memory80": dict(
        replan="frame", micro_motion=0.003, continue_start=True, end_in_flight=True, medoid=True,
        landing_mode_radius=0.15, onset_memory=0.8),
}
PARTS = {"action": ACTIONS, "cues": CUES, "sampler": SAMPLERS, "inference": INFERENCES,
         "execution": EXECUTIONS}


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One design as the names of its parts (each a key of the part's registry)."""

    action: str
    cues: str
    sampler: str
    inference: str
    execution: str

    def __post_init__(self):
        for part, registry in PARTS.items():
            if getattr(self, part) not in registry:
                raise UserError(f"design part {part}={getattr(self, part)!r} is unknown; known: "
                                f"{sorted(registry)} (experiments/configs/gaze_designs.py)")


DESIGNS = {
    "paper": Recipe("per_frame_change", "none", "original", "argmin", "every_step"),
    "facilitator": Recipe("goal_offset_chunks", "time_speech_open_loop", "near_expert",
                          "coherent_mean16", "replan4_soft"),
    # Decisive shifts (the `run` schedule's default): a plan of up to two minimum-jerk shifts,
    # its onsets and first landing learned; a shift under way at the start continued, a late
    # one ending in flight.
    "decisive": Recipe("shift_plan", "time_speech_age_velocity_open_loop", "near_expert",
                       "mean16", "shift_frame_flight"),
    # ... one shift or two drawn as the 64 best samples vote, then the mean of the winners' 16
    # best (the `table` and `original` schedules' default; docs/gaze_study.md §D6).
    "decisive_sampled_vote": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                    "near_expert", "mean64", "shift_frame_flight_sampled_vote"),
    # ... the vote of every frame so far against the share drawn (§D6).
    "decisive_pooled_vote": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                   "near_expert", "mean64", "shift_frame_flight_pooled_vote"),
    # ... the plan the one of the 64 best samples whose path lies nearest their mean (§D8).
    "decisive_medoid": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                              "near_expert", "mean64", "shift_frame_flight_medoid"),
    # ... with the first landing averaged over the samples near the medoid's.
    "decisive_medoid_mode": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                   "near_expert", "mean64", "shift_frame_flight_medoid_mode"),
    # ... trained with the faces cue too (docs/gaze_study.md §D10).
    "decisive_medoid_faces": Recipe("shift_plan", "time_speech_age_velocity_faces_open_loop",
                                    "near_expert", "mean64", "shift_frame_flight_medoid_mode"),
    # ... with the onsets averaged over the frames' plans (μ = 0.5 and 0.8 per frame).
    # ... its counter-examples spread over the action range, none near the expert's.
    "decisive_medoid_spread": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                     "spread", "mean64", "shift_frame_flight_medoid_mode"),
    # ... *when* the first shift starts from an exhaustive energy over the crossing frame
    # (docs/gaze_study.md §D11, §D13), *where* and whether two from the plan's medoid.
    "decisive_medoid_timed": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                    "near_expert", "mean64",
                                    "shift_frame_flight_medoid_mode_timed"),
    "decisive_medoid_timed_plan": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                         "near_expert", "mean64",
                                         "shift_frame_flight_medoid_mode_timed_plan"),
    "decisive_medoid_timed_sampled": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                            "near_expert", "mean64",
                                            "shift_frame_flight_medoid_mode_timed_sampled"),
    "decisive_medoid_timed60": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                      "near_expert", "mean64",
                                      "shift_frame_flight_medoid_mode_timed60"),
    "decisive_medoid_memory50": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                       "near_expert", "mean64",
                                       "shift_frame_flight_medoid_mode_memory50"),
    "decisive_medoid_memory80": Recipe("shift_plan", "time_speech_age_velocity_open_loop",
                                       "near_expert", "mean64",
                                       "shift_frame_flight_medoid_mode_memory80"),
}
# Where a one-change ablation swaps two parts at once because the first alone is not a
# design: without chunks there are no 4 steps per plan to execute; without the start-velocity
# cue there is no shift under way to continue.
_COUPLED = {("facilitator", "action", "goal_offset_steps"): {"execution": "every_step_soft"},
            ("decisive", "cues", "time_speech_age_open_loop"): {"execution": "shift_frame_end_flight"},
            ("decisive", "cues", "time_speech_open_loop"): {"execution": "shift_frame_end_flight"}}
# The one-change ablations of the designs worth a row each in the study table.
ABLATIONS = {"facilitator": {"action": ("goal_offset_steps", "setpoint_chunks",
                                        "goal_offset_chunks_linear"),
                             "cues": ("time_open_loop", "open_loop"),
                             "sampler": ("original",), "inference": ("argmin",),
                             "execution": ("replan4",)},
             "decisive": {"action": ("shift_onset",),
                          "cues": ("time_speech_age_open_loop", "time_speech_open_loop"),
                          "inference": ("argmin", "mean64"),
                          "execution": ("shift_frame", "shift_frame_continue", "shift_event",
                                        "shift_frame_still", "shift_frame_flight_mode",
                                        "shift_frame_flight_vote")}}


def ablations(base: str) -> dict[str, Recipe]:
    """`{"<base>-<part>-<preset>": recipe}`: `base` with one part swapped, for each entry of
    `ABLATIONS[base]`."""
    recipe = DESIGNS[base]
    out = {}
    for part, presets in ABLATIONS.get(base, {}).items():
        for preset in presets:
            swap = {part: preset, **_COUPLED.get((base, part, preset), {})}
            out[f"{base}-{part}-{preset}"] = dataclasses.replace(recipe, **swap)
    return out


def all_designs() -> dict[str, Recipe]:
    """The named designs and the generated ablations."""
    out = dict(DESIGNS)
    for base in ABLATIONS:
        out.update(ablations(base))
    return out


@dataclasses.dataclass(frozen=True)
class Design:
    """A resolved design: its `GazeDesign` and each agent's config overrides."""

    name: str
    recipe: Recipe
    gaze: GazeDesign
    ibc: dict
    mse: dict

    def overrides(self, agent: str) -> dict:
        return self.ibc if agent == "ibc" else self.mse


def get(name: str) -> Design:
    """The design `name` (a key of `all_designs()`), resolved; `UserError` if unknown."""
    known = all_designs()
    if name not in known:
        raise UserError(f"task.designs: unknown design {name!r}; known: {sorted(known)} "
                        "(experiments/configs/gaze_designs.py)")
    r = known[name]
    fields = {**ACTIONS[r.action], **CUES[r.cues], **EXECUTIONS[r.execution]}
    return Design(name=name, recipe=r, gaze=GazeDesign(**fields),
                  ibc={**SAMPLERS[r.sampler], **INFERENCES[r.inference]}, mse={})


def names(spec) -> list[str]:
    """`"paper,facilitator"` (or a sequence) → the list of names, each checked."""
    out = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    if not out:
        raise UserError("task.designs lists no design")
    for n in out:
        get(n)
    return out


def apply(agent_config, overrides: dict):
    """A copy of `agent_config` with the dotted `overrides` set (each key must exist)."""
    c = copy.deepcopy(agent_config)
    for key, value in overrides.items():
        set_dotted(c, key, value, "design override")
    return c
