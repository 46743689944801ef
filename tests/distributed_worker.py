"""One process of a distributed gaze IBC training run, for tests/test_distributed.py:

  python -m tests.distributed_worker --out=OUT.json --workdir=DIR --steps=N \
      [--coordinator=127.0.0.1:PORT --num_processes=2 --process_id=R]

Trains the gaze IBC agent (the `run` schedule, shrunk) on episodes of one simulated session
over `data_mesh()` (every device of every process) and writes, from process 0, the logged
rows, the process / device counts and the actions the returned state picks (so evaluation
after training works on each process' replica). `tiny_run` is also called in-process, as the
one-process reference.
"""
from __future__ import annotations

import argparse
import json


def tiny_run(workdir: str, steps: int, mesh) -> dict:
    import jax
    import numpy as np

    from data_prep.gaze.simulator import SimConfig, simulate_session
    from data_prep.gaze.windows import make_episodes
    from experiments.configs.gaze import get_config
    from experiments.gaze.pipeline import prepare_training
    from ibc_jax import configs
    from ibc_jax.tasks.gaze import design
    from ibc_jax.training import train

    table, _ = simulate_session(SimConfig(num_people=4, num_frames=400,
                                          facilitator_type="teacher"), seed=0, name="s0")
    eps, _ = make_episodes(table, stride=20)
    c = get_config("run").ibc
    c.network.width = 32
    c.langevin.num_iterations = 2
    c.train.batch_size = 32
    c.train.num_steps = steps
    c.train.log_every = 10
    c.train.checkpoint_every = 20
    c.inference.num_action_samples = 16
    data, _, agent, state = prepare_training(c, eps, design.PAPER_PROTOCOL)
    state, history = train(agent, state, data, configs.make_train_config(c), workdir=workdir,
                           progress=False, mesh=mesh)
    act = jax.jit(jax.vmap(agent.act, in_axes=(None, 0, None)))
    actions = act(state, data["observation"][:4], jax.random.key(1))
    return {"history": history, "actions": np.asarray(actions).tolist(),
            "step": int(state.step), "processes": jax.process_count(),
            "devices": jax.device_count()}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--workdir", required=True)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--coordinator")
    p.add_argument("--num_processes", type=int)
    p.add_argument("--process_id", type=int)
    a = p.parse_args()
    from ibc_jax import distributed

    distributed.initialize(distributed.ClusterSpec(a.coordinator, a.num_processes,
                                                   a.process_id))
    from ibc_jax.training import data_mesh

    out = tiny_run(a.workdir, a.steps, data_mesh())
    if distributed.is_primary():
        with open(a.out, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main()
