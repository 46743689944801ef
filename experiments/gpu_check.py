"""A few minutes on one accelerator: do the hot paths run there, agree with the CPU, and how fast.

  python -m experiments.gpu_check                 # on a GPU machine (a few minutes)
  python -m experiments.gpu_check --tiny          # seconds, on any machine (a smoke test)

Each check runs the same computation on the default device (the GPU when JAX sees one) and on
the host CPU, and prints both times and their agreement:

  l2cs     the L2CS estimator (ResNet-50 at 448 x 448 with random weights and BatchNorm
           statistics of the real size; `--tiny`: the test trunk) on `--faces` random face
           crops: seconds per face on each side (after compiling), and the largest angle
           difference (degrees) at JAX's default matmul precision (on NVIDIA GPUs since
           Ampere: TF32 convolutions and products) and at `highest` (full f32)
  train    `--train_steps` IBC steps of the gaze task (the `run` schedule's agent, the paper's
           design, episodes of a simulated session): steps/s on each side (compiled, timed
           after a warm-up chunk), and the largest relative loss difference of the logged rows
  rollout  closed-loop rollouts of the state trained on the CPU, on `--episodes` episodes in
           the PD gaze env: seconds on each side (after compiling), the largest gaze
           difference (rad) and ASM on each side

On a machine without an accelerator both sides are the CPU (the numbers then only show the
script works). Writes the JSON to `--out`.
"""
from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np
from absl import flags

from ibc_jax import cli, devices
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

FLAGS = flags.FLAGS


@dataclasses.dataclass(frozen=True)
class CheckSettings:
    """Sizes of the three checks (`tiny()`: seconds on a CPU, for tests)."""

    l2cs_arch: str = "full"
    faces: int = 64
    batch_size: int = 16
    train_steps: int = 100
    train_chunk: int = 25
    batch: int = 128
    episodes: int = 64
    num_frames: int = 1200

    @staticmethod
    def tiny() -> CheckSettings:
        return CheckSettings(l2cs_arch="tiny", faces=6, batch_size=4, train_steps=4,
                             train_chunk=2, batch=16, episodes=4, num_frames=400)


def _timed(fn):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t


def check_l2cs(s: CheckSettings, accel, cpu) -> dict:
    from data_prep.video import l2cs

    arch = l2cs.L2CSArch.full() if s.l2cs_arch == "full" else l2cs.L2CSArch.tiny()
    variables = jax.jit(lambda k: l2cs.init_variables(arch, k))(jax.random.key(0))
    rng = np.random.default_rng(0)
    # BatchNorm statistics that are not the identity, so the fold is exercised.
    variables = {**variables, "batch_stats": jax.tree_util.tree_map(
        lambda x: np.asarray(x) + rng.uniform(0.0, 0.2, np.shape(x)).astype(np.float32),
        variables["batch_stats"])}
    faces = [rng.integers(0, 255, (224, 224, 3), dtype=np.uint8) for _ in range(s.faces)]
    out = {}
    for name, group in (("accelerator", [d for d in jax.local_devices()
                                         if d.platform == accel.platform]),
                        ("cpu", [d for d in jax.local_devices(backend="cpu")])):
        est = l2cs.GazeEstimator(arch, variables, batch_size=s.batch_size,
                                 mesh=l2cs.faces_mesh(group))
        est(faces[:est.batch_size])  # compile
        (yaw, pitch), seconds = _timed(lambda est=est: est(faces))
        out[name] = {"devices": len(group), "platform": group[0].platform,
                     "s_per_face": seconds / s.faces, "angles": np.stack([yaw, pitch])}
        if name == "accelerator" and accel.platform != "cpu":
            with jax.default_matmul_precision("highest"):
                est(faces[:est.batch_size])
                (hy, hp), hs = _timed(lambda est=est: est(faces))
            out["accelerator_highest"] = {"s_per_face": hs / s.faces,
                                          "angles": np.stack([hy, hp])}
    if "accelerator_highest" not in out:  # no accelerator: precision changes nothing
        out["accelerator_highest"] = out["accelerator"]
    ref = out["cpu"]["angles"]
    return {
        "faces": s.faces, "arch": s.l2cs_arch,
        "s_per_face": {k: v["s_per_face"] for k, v in out.items()},
        "faces_per_s": {k: 1.0 / v["s_per_face"] for k, v in out.items()},
        "max_abs_diff_deg": {k: float(np.degrees(np.abs(v["angles"] - ref).max()))
                             for k, v in out.items() if k != "cpu"},
    }


def _gaze_config(s: CheckSettings):
    """The `run` schedule's IBC config at the check's sizes."""
    from experiments.configs.gaze import get_config

    c = get_config("run").ibc
    c.train.batch_size = s.batch
    c.train.log_every = s.train_chunk
    c.train.checkpoint_every = 0
    if s.l2cs_arch == "tiny":
        c.network.width, c.langevin.num_iterations = 16, 2
        c.inference.num_action_samples = 16
    return c


def check_train_and_rollout(s: CheckSettings, accel, cpu) -> tuple[dict, dict]:
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import make_episodes
    from experiments.gaze.pipeline import prepare_training
    from ibc_jax import configs
    from ibc_jax.tasks.gaze import design, metrics
    from ibc_jax.tasks.gaze.env import make_rollouts
    from ibc_jax.tasks.gaze.policy import design_policy
    from ibc_jax.training import train

    table, _ = simulate_session(SimConfig(num_people=4, num_frames=s.num_frames,
                                          facilitator_type="teacher"), seed=0, name="check")
    eps, _ = make_episodes(table, stride=10)
    c = _gaze_config(s)
    train_cfg = configs.make_train_config(c)
    runs, trained = {}, None
    for name, device in (("accelerator", accel), ("cpu", cpu)):
        with jax.default_device(device):
            data, params, agent, state = prepare_training(c, eps, design.PAPER_PROTOCOL)
            train(agent, state, data, dataclasses.replace(train_cfg, num_steps=s.train_chunk),
                  progress=False)  # compiles the chunk the timed run uses
            t = time.perf_counter()
            final, history = train(agent, state, data, dataclasses.replace(
                train_cfg, num_steps=s.train_steps), progress=False)
            jax.block_until_ready(final)
            seconds = time.perf_counter() - t
        runs[name] = {"steps_per_s": s.train_steps / seconds,
                      "losses": [r["train/loss"] for r in history]}
        trained = (agent, final, params)
    a, b = np.asarray(runs["accelerator"]["losses"]), np.asarray(runs["cpu"]["losses"])
    train_out = {"steps": s.train_steps, "batch": s.batch,
                 "steps_per_s": {k: v["steps_per_s"] for k, v in runs.items()},
                 "max_rel_loss_diff": float(np.max(np.abs(a - b) / np.abs(b)))}
    agent, state, params = trained  # the CPU's, on both sides
    sel = eps.take(np.arange(min(s.episodes, len(eps))))
    rollouts = make_rollouts(lambda st: design_policy(design.PAPER_PROTOCOL, agent, st))
    p = params.with_episodes(sel).replace(servo_omega=design.PAPER_PROTOCOL.servo_omega)
    rolls = {}
    for name, device in (("accelerator", accel), ("cpu", cpu)):
        local_state, local_p = jax.device_put(state, device), jax.device_put(p, device)
        key = jax.device_put(jax.random.key(0), device)
        jax.block_until_ready(rollouts(local_state, local_p, key))  # compile
        (pred, _), seconds = _timed(lambda ls=local_state, lp=local_p, k=key: rollouts(ls, lp, k))
        pred = np.asarray(pred)
        rolls[name] = {"seconds": seconds, "pred": pred,
                       "asm": metrics.evaluate(pred, sel.fac, sel.goal, sel.fps)["asm"]}
    rollout_out = {"episodes": len(sel),
                   "seconds": {k: v["seconds"] for k, v in rolls.items()},
                   "asm": {k: v["asm"] for k, v in rolls.items()},
                   "max_abs_diff_rad": float(np.abs(rolls["accelerator"]["pred"]
                                                    - rolls["cpu"]["pred"]).max())}
    return train_out, rollout_out


def run_checks(s: CheckSettings) -> dict:
    accel, cpu = jax.devices()[0], jax.devices("cpu")[0]
    report = {"accelerator": f"{accel.platform}: {accel.device_kind}",
              "cpu": devices.cpu_model(), "jax": jax.__version__, "settings": dataclasses.asdict(s)}
    t0 = time.perf_counter()
    report["l2cs"] = check_l2cs(s, accel, cpu)
    report["train"], report["rollout"] = check_train_and_rollout(s, accel, cpu)
    report["seconds"] = time.perf_counter() - t0
    return report


def print_report(r: dict) -> None:
    same = r["accelerator"].startswith("cpu")
    print(f"default device {r['accelerator']}; host CPU {r['cpu']}; jax {r['jax']}"
          + ("  (no accelerator: the CPU against itself)" if same else ""))
    lc = r["l2cs"]
    print(f"l2cs ({lc['arch']}, {lc['faces']} faces): faces/s accelerator "
          f"{lc['faces_per_s']['accelerator']:.1f} (highest precision "
          f"{lc['faces_per_s']['accelerator_highest']:.1f}), cpu {lc['faces_per_s']['cpu']:.2f}; "
          f"max |angle diff| {lc['max_abs_diff_deg']['accelerator']:.2e} deg "
          f"(highest {lc['max_abs_diff_deg']['accelerator_highest']:.2e})")
    t = r["train"]
    print(f"train ({t['steps']} IBC steps, batch {t['batch']}): steps/s accelerator "
          f"{t['steps_per_s']['accelerator']:.1f}, cpu {t['steps_per_s']['cpu']:.1f}; "
          f"max relative loss diff {t['max_rel_loss_diff']:.2e}")
    ro = r["rollout"]
    print(f"rollout ({ro['episodes']} episodes): s accelerator {ro['seconds']['accelerator']:.2f}, "
          f"cpu {ro['seconds']['cpu']:.2f}; max |gaze diff| {ro['max_abs_diff_rad']:.2e} rad; "
          f"ASM {ro['asm']['accelerator']:.2f} / {ro['asm']['cpu']:.2f}")
    print(f"total {r['seconds']:.0f} s")


def define_flags() -> None:
    flags.DEFINE_bool("tiny", False, "Tiny sizes (seconds on a CPU): a smoke test.")
    flags.DEFINE_integer("faces", None, "Face crops for the L2CS check (default 64).")
    flags.DEFINE_integer("train_steps", None, "IBC steps timed (default 100).")
    flags.DEFINE_integer("episodes", None, "Rollout episodes (default 64).")
    flags.DEFINE_string("out", "experiments/results/gpu_check.json", "JSON output path.")


def main(argv):
    del argv
    s = CheckSettings.tiny() if FLAGS.tiny else CheckSettings()
    given = {k: getattr(FLAGS, k) for k in ("faces", "train_steps", "episodes")
             if getattr(FLAGS, k) is not None}
    for k, v in given.items():
        if v < 1:
            raise UserError(f"--{k} must be >= 1, got {v}")
    s = dataclasses.replace(s, **given)
    if s.train_steps % s.train_chunk:
        s = dataclasses.replace(s, train_chunk=s.train_steps)
    report = run_checks(s)
    print_report(report)
    atomic_json(FLAGS.out, report, default=float)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
