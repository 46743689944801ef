"""Evaluates a finished particle run again, with other inference settings (no retraining).

    python -m experiments.particle.reevaluate --run_dir=ibc_logs/particle_ibc_langevin/x \
        --dataset_path=data/tfds --episodes=100 \
        --set=inference.warm_start.enabled=true --set=inference.warm_start.num_iterations=5

Each `--set=section.field=value` (value parsed as JSON, else kept as a string) changes the run's
operative config before the agent is built; the checkpoint is the same. Prints the metrics and
the evaluation wall time (first call includes compilation, reported separately).
"""

from __future__ import annotations

import json
import time

from absl import flags

from ibc_jax import cli
from ibc_jax.errors import UserError


def apply_overrides(config, overrides: list[str]):
    """`["a.b.c=1", ...]` applied to a ConfigDict in place (JSON values)."""
    from ibc_jax.configs import set_dotted

    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep:
            raise UserError(f"--set {item!r}: expected section.field=value")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        set_dotted(config, path, value, "--set")
    return config


def reevaluate(run_dir: str, dataset_path: str, episodes: int, seed: int | None,
               overrides: list[str]) -> dict:
    from experiments.particle.pipeline import agent_and_normalization, load_run
    from ibc_jax import rollout
    from ibc_jax.tasks.particle import env as particle

    config, data, _, state = load_run(run_dir, dataset_path)
    with config.unlocked():
        apply_overrides(config, overrides)
    agent, _ = agent_and_normalization(config, data)
    params = particle.EnvParams(dim=config.data.dim)
    evaluate = particle.make_evaluator(lambda s: rollout.agent_policy(agent, s), params, episodes,
                                      config.eval.seed if seed is None else seed,
                                      config.data.sequence_length)
    t0 = time.time()
    metrics = evaluate(state)
    first = time.time() - t0
    return {"run_dir": run_dir, "episodes": episodes, "overrides": overrides,
            "eval_s_with_compile": round(first, 1), **metrics}


def define_flags():
    flags.DEFINE_string("run_dir", None, "A finished train_eval run directory.", required=True)
    flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir of the run's oracle data.")
    flags.DEFINE_integer("episodes", 100, "Evaluation episodes.")
    flags.DEFINE_integer("seed", None, "First evaluation seed (default: the run's eval.seed).")
    flags.DEFINE_multi_string("set", [], "section.field=value overrides of the run's config.")


def main(argv):
    del argv
    f = flags.FLAGS
    print(json.dumps(reevaluate(f.run_dir, f.dataset_path, f.episodes, f.seed, f.set), indent=2))


if __name__ == "__main__":
    define_flags()
    cli.run(main)
