"""The gaze policy designs the experiments compare (docs/gaze.md §11): action representation ×
observation cues × sampler, each a name the gaze config's `designs` lists
(`--gaze_config.designs=paper,setpoint_cues`).

An entry: `design` (the fields of `ibc_jax.tasks.gaze.design.GazeDesign`: action, horizon,
execute, ensemble, scale, asinh_scale, time_to_go, speaking; unset = the paper's), `ibc` and
`mse` (dotted overrides of the agent configs, e.g. the Langevin schedule), `note`. The run
directory of a (design, agent) is keyed by everything it changes, so designs never share
checkpoints unless they train the same thing. An *inference variant* (`checkpoints_of`: another
design; overrides of `inference.*` only) evaluates that design's checkpoints another way.

`SHORT_RUN`: the short-run Langevin schedule of issue #12 (10 iterations matching the original
100-iteration chain: step size 1.0, noise 0.3, per-step clip 0.5).
"""

from __future__ import annotations

import copy
import dataclasses

from ibc_jax.configs import set_dotted
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze.design import GazeDesign

SHORT_RUN = {"langevin.num_iterations": 10, "langevin.stepsize_init": 1.0,
             "langevin.noise_scale": 0.3, "langevin.delta_action_clip": 0.5}
# SHORT_RUN with a quarter of the training chains started near the expert (sharper minima).
NEAR = {**SHORT_RUN, "chains.fraction_near_expert": 0.25, "chains.near_expert_std": 0.05}
# NEAR, sharper: 16 counter-examples, half of them started at the expert + N(0, 0.02²).
SHARP = {**NEAR, "chains.fraction_near_expert": 0.5, "chains.near_expert_std": 0.02,
         "ibc.num_counter_examples": 16}
CUES = {"time_to_go": True, "speaking": True}
# Goal-offset chunks of 8 (4 executed), asinh scale 0.02 rad, both cues; open loop: the default's.
S02 = {"action": "goal_offset", "scale": "asinh", "asinh_scale": 0.02, "horizon": 8, "execute": 4,
       **CUES}
OPENLOOP_S02 = {**S02, "feedback": False}
# The design whose checkpoints the coherent inference variants evaluate.
COHERENT = "goal_offset_chunk_openloop_sharp_s02_coherent"

DESIGNS = {
    "paper": dict(design={}, note="the paper's protocol: per-frame change, no cues"),
    "paper_ttg": dict(design={"time_to_go": True}, note="the earlier time-to-go ablation"),
    "change_cues_asinh": dict(
        design={"scale": "asinh", **CUES}, ibc=NEAR,
        note="per-frame change, asinh-scaled (heavy tails), both cues"),
    "setpoint_cues": dict(design={"action": "setpoint", **CUES}, ibc=NEAR,
                          note="absolute setpoint, one step, both cues"),
    "goal_offset_cues": dict(
        design={"action": "goal_offset", "scale": "asinh", **CUES}, ibc=NEAR,
        note="setpoint relative to the goal, asinh-scaled, one step, both cues"),
    "goal_offset_chunk": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4, **CUES},
        ibc=SHORT_RUN, note="goal-offset chunks of 8, 4 executed per plan, both cues"),
    "goal_offset_chunk_near": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4, **CUES},
        ibc=NEAR,
        note="as goal_offset_chunk; a quarter of the counter-example chains start near the "
             "expert (sharper energy minima)"),
    "goal_offset_chunk_ens": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 2,
                "ensemble": 0.1, **CUES},
        ibc=NEAR, note="goal-offset chunks of 8 re-planned every 2 steps, the 4 "
                       "overlapping plans temporally ensembled (m = 0.1)"),
    "goal_offset_chunk_openloop": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4,
                "feedback": False, **CUES},
        ibc=SHORT_RUN, note="as goal_offset_chunk, but the observation shows the episode's "
                            "start gaze instead of the current one (open-loop setpoint plan)"),
    "goal_offset_chunk_openloop_near": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4,
                "feedback": False, **CUES},
        ibc=NEAR, note="as goal_offset_chunk_openloop with the NEAR sampler"),
    "goal_offset_chunk_big": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4, **CUES},
        ibc={**NEAR, "inference.num_action_samples": 256, "inference.langevin_num_iterations": 20},
        note="as goal_offset_chunk_near, inference 256 chains x 20 iterations (not 64 x 10)"),
    "goal_offset_chunk_sharp": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4, **CUES},
        ibc=SHARP,
        note="as goal_offset_chunk_near, 16 counter-examples, half of them started at the "
             "expert + N(0, 0.02²)"),
    "goal_offset_chunk_s02": dict(
        design=S02,
        ibc=NEAR, note="as goal_offset_chunk_near, asinh scale 0.02 rad (finer near the goal)"),
    "goal_offset_chunk_openloop_s02": dict(
        design=OPENLOOP_S02,
        ibc=NEAR, note="open-loop goal-offset chunks, asinh scale 0.02 rad, NEAR sampler"),
    "goal_offset_chunk_sharp_s02": dict(
        design=S02,
        ibc=SHARP, note="goal-offset chunks, asinh scale 0.02 rad, SHARP sampler"),
    "goal_offset_chunk_openloop_sharp_s02": dict(
        design=OPENLOOP_S02,
        ibc=SHARP, note="open-loop goal-offset chunks, asinh scale 0.02 rad, SHARP sampler"),
    "goal_offset_chunk_openloop_s02_ens": dict(
        design={**OPENLOOP_S02, "execute": 2, "ensemble": 0.0},
        ibc=NEAR, note="as goal_offset_chunk_openloop_s02, re-planned every 2 steps, the 4 "
                       "overlapping plans averaged (m = 0)"),
    "goal_offset_chunk_openloop_s02_k8": dict(
        design={**OPENLOOP_S02, "execute": 8},
        ibc=NEAR, note="as goal_offset_chunk_openloop_s02, all 8 steps of a plan executed"),
    "goal_offset_chunk_openloop_sharp_s02_ens": dict(
        design={**OPENLOOP_S02, "execute": 2, "ensemble": 0.0},
        ibc=SHARP, note="as goal_offset_chunk_openloop_s02_ens with the SHARP sampler"),
    "goal_offset_chunk_openloop_sharp_s02_dct4": dict(
        design={**OPENLOOP_S02, "basis": 4},
        ibc=SHARP, note="as goal_offset_chunk_openloop_sharp_s02, each chunk as its first 4 DCT "
                        "coefficients per axis (8-D instead of 16-D, smooth by construction)"),
    "goal_offset_h16_openloop_sharp_s02_dct6": dict(
        design={"action": "goal_offset", "scale": "asinh", "asinh_scale": 0.02, "horizon": 16,
                "execute": 8, "basis": 6, "feedback": False, **CUES},
        ibc=SHARP, note="chunks of 16 executed 8 at a time (Diffusion Policy's), as 6 DCT "
                        "coefficients per axis (12-D), open loop, SHARP sampler"),
    "goal_offset_chunk_openloop_sharp_s02_ema": dict(
        design=OPENLOOP_S02,
        ibc={**SHARP, "optimizer.ema_decay": 0.995},
        mse={"optimizer.ema_decay": 0.995},
        note="as goal_offset_chunk_openloop_sharp_s02, acting with a moving average of the "
             "parameters (decay 0.995)"),
    "goal_offset_chunk_openloop_sharp_s02_coherent": dict(
        design=OPENLOOP_S02,
        ibc={**SHARP, "inference.coherence": 2.0},
        note="as goal_offset_chunk_openloop_sharp_s02, each re-plan choosing, among its final "
             "samples, by energy + 2 x mean squared distance to the previous plan (backward "
             "coherence, Bidirectional Decoding)"),
    "goal_offset_chunk_openloop_sharp_s02_coherent10": dict(
        design=OPENLOOP_S02,
        ibc={**SHARP, "inference.coherence": 10.0},
        note="as goal_offset_chunk_openloop_sharp_s02_coherent with weight 10"),
    "goal_offset_chunk_openloop_sharp_s02_coherent30": dict(
        design=OPENLOOP_S02,
        ibc={**SHARP, "inference.coherence": 30.0},
        note="as goal_offset_chunk_openloop_sharp_s02_coherent with weight 30"),
    # Inference variants of goal_offset_chunk_openloop_sharp_s02 and of COHERENT (their
    # checkpoints, sampled another way): each plan the mean of its m lowest-energy final
    # samples (in radians).
    **{f"goal_offset_chunk_openloop_sharp_s02_mean{m}": dict(
        checkpoints_of="goal_offset_chunk_openloop_sharp_s02",
        ibc={"inference.average": m},
        note=f"as goal_offset_chunk_openloop_sharp_s02, each plan the mean of its {m} "
             "lowest-energy final samples (inference only)") for m in (4, 8, 16, 32)},
    **{f"goal_offset_chunk_openloop_sharp_s02_coherent_mean{m}": dict(
        checkpoints_of=COHERENT,
        ibc={"inference.average": m},
        note=f"as goal_offset_chunk_openloop_sharp_s02_coherent, each plan the mean of its {m} "
             "best final samples by energy + coherence (inference only)") for m in (8, 16, 32)},
    # ... weighted by the energy model's probabilities, softmax(−E / T), over the m best.
    **{f"goal_offset_chunk_openloop_sharp_s02_coherent_mean{m}_T{t:g}": dict(
        checkpoints_of=COHERENT,
        ibc={"inference.average": m, "inference.average_temperature": t},
        note=f"as goal_offset_chunk_openloop_sharp_s02_coherent_mean{m}, the samples weighted "
             f"by softmax(-E / {t:g})") for m in (16, 64) for t in (0.3, 1.0, 3.0)},
    "goal_offset_chunk_openloop_sharp_s02_dct4_coherent": dict(
        checkpoints_of="goal_offset_chunk_openloop_sharp_s02_dct4",
        ibc={"inference.coherence": 2.0},
        note="goal_offset_chunk_openloop_sharp_s02_dct4 with coherent re-plans (weight 2)"),
    "goal_offset_h16_openloop_sharp_s02_dct6_coherent": dict(
        checkpoints_of="goal_offset_h16_openloop_sharp_s02_dct6",
        ibc={"inference.coherence": 2.0},
        note="goal_offset_h16_openloop_sharp_s02_dct6 with coherent re-plans (weight 2)"),
    # ... and the overlapping plans of re-plans every k steps averaged (ACT's ensembling).
    **{f"goal_offset_chunk_openloop_sharp_s02_coherent_mean8_ens{k}": dict(
        checkpoints_of=COHERENT,
        design={"execute": k, "ensemble": 0.0},
        ibc={"inference.average": 8},
        note=f"as goal_offset_chunk_openloop_sharp_s02_coherent_mean8, re-planned every {k} "
             "steps, the overlapping plans averaged") for k in (1, 2, 4)},
    # ... executed by a softer servo (a low-pass on the setpoints).
    **{f"goal_offset_chunk_openloop_sharp_s02_coherent_mean{m}{e}_servo{w}": dict(
        checkpoints_of=COHERENT,
        design={"servo_omega": float(w), **({"execute": 2, "ensemble": 0.0} if e else {})},
        ibc={"inference.average": m},
        note=f"as goal_offset_chunk_openloop_sharp_s02_coherent_mean{m}{e}, the PD servo at "
             f"ω = {w} rad/s instead of 300")
      for m in (8, 16) for w in (20, 30, 40, 60) for e in ("", "_ens2")},
    # ... with the plan fed L steps ahead (feed-forward for the soft servo's lag).
    **{f"goal_offset_chunk_openloop_sharp_s02_coherent_mean8_servo{w}_lead{lead}": dict(
        checkpoints_of=COHERENT,
        design={"servo_omega": float(w), "servo_lead": lead},
        ibc={"inference.average": 8},
        note=f"as goal_offset_chunk_openloop_sharp_s02_coherent_mean8_servo{w}, each step "
             f"executing the plan's setpoint {lead} steps ahead")
      for w in (20, 30) for lead in (1, 2, 3)},
    # ... and each plan's samples polished by a noiseless second Langevin pass (10 steps).
    **{f"goal_offset_chunk_openloop_sharp_s02{c}_polish{tag}": dict(
        checkpoints_of=f"goal_offset_chunk_openloop_sharp_s02{c}",
        ibc={"inference.optimize_again": True,
             "langevin.again_num_iterations": 10, "langevin.again_noise_scale": 0.0,
             "langevin.again_stepsize_init": step, "langevin.again_stepsize_final": step / 10},
        note=f"as goal_offset_chunk_openloop_sharp_s02{c}, the final samples polished by 10 "
             f"noiseless Langevin steps (step {step} → {step / 10:g}; inference only)")
      for c in ("", "_coherent") for tag, step in (("", 0.1), ("3", 0.3))},
    # Ablations of goal_offset_chunk_openloop_sharp_s02 (one change each).
    "openloop_sharp_s02_ttg": dict(
        design={"action": "goal_offset", "scale": "asinh", "asinh_scale": 0.02, "horizon": 8,
                "execute": 4, "feedback": False, "time_to_go": True},
        ibc=SHARP, note="goal_offset_chunk_openloop_sharp_s02 without the speaking cue"),
    "openloop_sharp_s02_nocues": dict(
        design={"action": "goal_offset", "scale": "asinh", "asinh_scale": 0.02, "horizon": 8,
                "execute": 4, "feedback": False},
        ibc=SHARP, note="goal_offset_chunk_openloop_sharp_s02 without either cue"),
    "openloop_sharp_s02_h1": dict(
        design={"action": "goal_offset", "scale": "asinh", "asinh_scale": 0.02,
                "feedback": False, **CUES},
        ibc=SHARP, note="goal_offset_chunk_openloop_sharp_s02 without chunks (H = k = 1)"),
    "openloop_sharp_setpoint": dict(
        design={"action": "setpoint", "horizon": 8, "execute": 4, "feedback": False, **CUES},
        ibc=SHARP, note="goal_offset_chunk_openloop_sharp_s02 with absolute setpoints "
                        "(linear scale) instead of goal offsets"),
    "openloop_sharp_lin": dict(
        design={"action": "goal_offset", "horizon": 8, "execute": 4, "feedback": False, **CUES},
        ibc=SHARP, note="goal_offset_chunk_openloop_sharp_s02 with a linear action scale"),
    "goal_offset_chunk_lin": dict(
        design={"action": "goal_offset", "horizon": 8, "execute": 4, **CUES},
        ibc=NEAR, note="as goal_offset_chunk_near, linear action scale"),
    "goal_offset_chunk_warm": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4, **CUES},
        ibc={**NEAR, "inference.warm_start.enabled": True,
             "inference.warm_start.stepsize_init": 1.0},
        note="as goal_offset_chunk_near; each re-plan's chains start around the previous plan "
             "advanced by 4 steps (64 warm + 64 uniform chains, 10 iterations)"),
    "goal_offset_chunk_ttg": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4,
                "time_to_go": True},
        ibc=NEAR, note="as goal_offset_chunk_near without the speaking cue"),
    "goal_offset_chunk_nocues": dict(
        design={"action": "goal_offset", "scale": "asinh", "horizon": 8, "execute": 4},
        ibc=NEAR, note="as goal_offset_chunk_near without either cue"),
}


# Override keys that leave training alone (an inference variant may set only these): the
# inference section, and the 'optimize again' pass of the Langevin section (run at inference).
INFERENCE_ONLY = ("inference.", "langevin.again_")
# Design fields that change how a trained policy's plans are executed, not what it learns.
EXECUTION_FIELDS = ("execute", "ensemble", "servo_omega", "servo_lead")


def get(name: str) -> dict:
    """The entry `name` with every field present: `design` (a `GazeDesign`), `ibc`, `mse`,
    `note`, `checkpoints_of` (the design whose trained checkpoints it evaluates, or None).

    An entry with `checkpoints_of` is an *inference variant*: it inherits that design's fields
    and overrides, and may change only `INFERENCE_ONLY` keys (how the trained energy is sampled)
    and the design's `EXECUTION_FIELDS` (how plans are executed), so it is evaluated on the
    source's checkpoints instead of training again."""
    if name not in DESIGNS:
        raise UserError(f"gaze_config.designs: unknown design {name!r}; known: "
                        f"{sorted(DESIGNS)} (experiments/configs/gaze_designs.py)")
    entry = DESIGNS[name]
    source_name = entry.get("checkpoints_of")
    if source_name is None:
        return {"name": name, "design": GazeDesign.from_config(entry.get("design", {})),
                "ibc": dict(entry.get("ibc", {})), "mse": dict(entry.get("mse", {})),
                "note": entry.get("note", ""), "checkpoints_of": None}
    where = f"design {name!r} (experiments/configs/gaze_designs.py)"
    if source_name not in DESIGNS or DESIGNS[source_name].get("checkpoints_of"):
        raise UserError(f"{where}: checkpoints_of must name a design that trains, got "
                        f"{source_name!r}")
    bad = sorted(set(entry.get("design", {})) - set(EXECUTION_FIELDS))
    if bad:
        raise UserError(f"{where}: an inference variant takes the design of {source_name!r} "
                        f"and may change only how plans are executed {EXECUTION_FIELDS}; "
                        f"drop {bad} from its 'design' field")
    source = get(source_name)
    for agent in ("ibc", "mse"):
        bad = [k for k in entry.get(agent, {}) if not k.startswith(INFERENCE_ONLY)]
        if bad:
            raise UserError(f"{where}: an inference variant may override only keys starting "
                            f"with {INFERENCE_ONLY} (it reuses the checkpoints of "
                            f"{source_name!r}), got {bad}")
    design = dataclasses.replace(source["design"], **dict(entry.get("design", {})))
    return {"name": name, "design": GazeDesign.from_config(dataclasses.asdict(design)),
            "ibc": {**source["ibc"], **entry.get("ibc", {})},
            "mse": {**source["mse"], **entry.get("mse", {})},
            "note": entry.get("note", ""), "checkpoints_of": source_name}


def names(spec) -> list[str]:
    """`"paper,setpoint_cues"` (or a sequence) → the list of names, each checked."""
    out = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    if not out:
        raise UserError("gaze_config.designs lists no design")
    for n in out:
        get(n)
    return out


def apply(agent_config, overrides: dict):
    """A copy of `agent_config` with the dotted `overrides` set (each key must exist)."""
    c = copy.deepcopy(agent_config)
    for key, value in overrides.items():
        set_dotted(c, key, value, "design override")
    return c
