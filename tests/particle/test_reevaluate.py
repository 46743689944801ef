"""Re-evaluating a finished run with other inference settings."""

import pytest

from experiments.configs import particle_ibc_langevin
from experiments.particle import pipeline, reevaluate
from ibc_jax.errors import UserError


def test_reevaluate_applies_overrides_and_matches_the_run(tmp_path):
    c = particle_ibc_langevin.get_config("tiny")
    c.data.dataset_path = str(tmp_path / "tfds")
    run = str(tmp_path / "run")
    summary = pipeline.train_eval(c, run, progress=False)
    same = reevaluate.reevaluate(run, c.data.dataset_path, c.eval.num_episodes, None, [])
    assert same["success"] == summary["eval/success"]
    assert same["avg_dist_first_goal"] == pytest.approx(summary["eval/avg_dist_first_goal"],
                                                        rel=1e-5)
    warm = reevaluate.reevaluate(run, c.data.dataset_path, 3, 5,
                                 ["inference.warm_start.enabled=true",
                                  "inference.warm_start.num_iterations=2"])
    assert warm["episodes"] == 3 and 0.0 <= warm["success"] <= 1.0
    assert warm["avg_dist_first_goal"] != same["avg_dist_first_goal"]


@pytest.mark.parametrize("item, message", [("inference", "section.field=value"),
                                           ("nosuch.x=1", "no section 'nosuch'"),
                                           ("inference.nosuch=1", "no field 'nosuch'")])
def test_bad_overrides_are_named(item, message):
    import ml_collections

    config = ml_collections.ConfigDict({"inference": {"num_action_samples": 8}})
    with pytest.raises(UserError, match=message):
        reevaluate.apply_overrides(config, [item])
