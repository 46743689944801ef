"""Benchmark of the live facilitator's step (`Facilitator.step`, batch 1, the default model of
`experiments/configs/gaze_live.py`): per-step latency over a replayed session, alone and with
the 360° video → gaze pipeline running beside it on the same cores.

    python -m experiments.bench_live [--steps=12000] [--where_members=4]
        [--out=experiments/results/bench_live.json]

Each configuration runs in a process of its own (XLA's threading is fixed at start-up):

* `alone`: the step with XLA's default threading;
* `alone_1thread`: one XLA thread for the step (`--xla_cpu_multi_thread_eigen=false`), what a
  robot's control process should use — the tick is a few small matrix products, which
  threads only slow down;
* `beside_video`, `beside_video_niced`: one thread, while `experiments.bench_video` (the
  L2CS forward on all cores) runs beside it — as is, and at a lower priority (`nice 10`).

Latency is wall time per `step` call, proposals included (the *when* model on every tick that
is not in a shift, the *where* draw — 512 candidates scored by each member of the default
*where* ensemble — on the ticks it fires), timed with `time.perf_counter` after a warm-up;
p50, p99 and max over `--steps` steps, and the number of shifts launched. The models'
parameters are random (latency does not depend on training; the *when* model's normaliser
is fitted to a 3 % shift-start rate, about the human's): the bench needs no trained export.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from absl import flags

from ibc_jax import cli, devices
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
MODES = {"alone": ("", False, False), "alone_1thread": (ONE_THREAD, False, False),
         "beside_video": (ONE_THREAD, True, False),
         "beside_video_niced": (ONE_THREAD, True, True)}


def define_flags() -> None:
    flags.DEFINE_integer("steps", 12_000, "Timed steps per configuration (>= 10,000).")
    flags.DEFINE_list("modes", list(MODES), "Configurations to run.")
    flags.DEFINE_string("out", "experiments/results/bench_live.json", "JSON output.")
    flags.DEFINE_string("child", None, "Internal: run one timing in this process.")
    flags.DEFINE_integer("where_members", 0, "Members of the *where* ensemble (0: the `run` "
                         "schedule's, the default model).")


def time_steps(steps: int, where_members: int = 0) -> dict:
    """In this process: a facilitator with the default config and random parameters, stepped
    over a simulated six-person session; per-step latencies (ms)."""
    import jax

    from data_prep.gaze.replay import observation_lines
    from data_prep.gaze.simulator import SimConfig, simulate_session
    from experiments.configs.gaze_live import get_config
    from ibc_jax import configs
    from ibc_jax.agents.ensemble import stack_states
    from ibc_jax.normalizers import fit_normalization
    from ibc_jax.tasks.gaze import live
    from ibc_jax.tasks.gaze.facilitator import Facilitator
    from ibc_jax.tasks.gaze.facilitator_export import export

    c = get_config("run")
    cfg = live.LiveConfig(**dict(c.live))
    rng = np.random.default_rng(0)

    def random_agent(section, act):
        agent = configs.make_agent(section, live.LIVE_LAYOUT.dim, act.shape[1])
        obs = rng.normal(size=(len(act), agent.obs_dim))
        norm = fit_normalization(obs, act, act.min(0), act.max(0), agent.action_norm)
        return agent, agent.init(jax.random.key(0), norm)

    members = where_members or int(c.task.where_members)   # default: the `run` schedule's
    where = [random_agent(c.ibc, rng.normal(size=(64, cfg.act_dim))) for _ in range(members)]
    state = where[0][1] if members == 1 else stack_states([s for _, s in where])
    when = None
    if cfg.target == "hazard":   # fires on about as many ticks as the human starts a shift on
        _, when_state = random_agent(c.when, (rng.uniform(size=(64, 1)) < 0.03).astype(float))
        when = (configs.operative(c.when), when_state)
    table, _ = simulate_session(SimConfig(num_people=6, num_frames=steps + 200), seed=4)
    with tempfile.TemporaryDirectory() as tmp:
        path = export(os.path.join(tmp, "fac"), configs.operative(c.ibc), state, cfg,
                      when=when, members=members)
        t0 = time.perf_counter()
        fac = Facilitator.load(path)
        load_s = time.perf_counter() - t0
    lines = [json.loads(x) for x in observation_lines(table)]
    fac.reset(lines[0]["seats"], lines[0]["robot"])
    for obs in lines[1:201]:            # warm-up
        fac.step(obs)
    lat = np.empty(steps)
    shifting = launches = 0
    before = "fixating"
    for i, o in enumerate(lines[201:201 + steps]):
        t0 = time.perf_counter()
        out = fac.step(o)
        lat[i] = time.perf_counter() - t0
        shifting += out["state"] == "shifting"
        launches += before != "shifting" and out["state"] == "shifting"
        before = out["state"]
    ms = lat * 1e3
    return {"steps": steps, "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean()), "load_and_compile_s": load_s,
            "ticks_in_a_shift": int(shifting), "shifts": int(launches),
            "where_members": members}


def run_mode(name: str, steps: int, where_members: int = 0) -> dict:
    flags_, beside, niced = MODES[name]
    env = dict(os.environ)
    if flags_:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flags_).strip()
    video = None
    if beside:
        scratch = tempfile.mkdtemp(prefix="bench_live_video_")
        cmd = [sys.executable, "-m", "experiments.bench_video", "--roofline_only",
               "--roofline_rounds=1000", f"--out={os.path.join(scratch, 'video.json')}"]
        if niced:
            cmd = ["nice", "-n", "10", *cmd]
        video = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(20)                  # let it reach its forward passes
    try:
        r = subprocess.run([sys.executable, "-m", "experiments.bench_live", f"--child={name}",
                            f"--steps={steps}", f"--where_members={where_members}"],
                           env=env, capture_output=True, text=True, timeout=3600)
    finally:
        if video is not None:
            video.kill()
            video.wait()
    if r.returncode != 0:
        raise RuntimeError(f"{name}: {r.stderr[-2000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out.update(mode=name, xla_flags=flags_, video_beside=beside, video_niced=niced)
    return out


def main(_):
    f = flags.FLAGS
    if f.where_members < 0:
        raise UserError(f"--where_members must be >= 0 (0: the run schedule's), got "
                        f"{f.where_members}")
    if f.child:
        print(json.dumps(time_steps(f.steps, f.where_members)))
        return
    cli.quiet_libraries()
    results = {"cpu": devices.cpu_model(), "cores": os.cpu_count(), "modes": []}
    print(f"live facilitator step latency, {f.steps} steps, {results['cpu']}, "
          f"{results['cores']} cores")
    print("| mode | p50 ms | p99 ms | max ms | load + compile s |\n|---|---|---|---|---|")
    for name in f.modes:
        r = run_mode(name, f.steps, f.where_members)
        results["modes"].append(r)
        print(f"| {name} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.1f} | "
              f"{r['load_and_compile_s']:.1f} |", flush=True)
    atomic_json(f.out, results)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
