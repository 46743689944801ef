"""The design registry (`experiments/configs/gaze_designs.py`): designs composed from named
parts, the product default, its generated one-change ablations, and no dead entries."""

import dataclasses

import pytest

from experiments.configs import gaze, gaze_designs
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze.design import PAPER_PROTOCOL, GazeDesign


def test_the_paper_and_the_product_default():
    paper = gaze_designs.get("paper")
    assert paper.gaze == PAPER_PROTOCOL and paper.ibc == {} and paper.mse == {}
    d = gaze_designs.get("facilitator")
    assert d.gaze == GazeDesign(action="goal_offset", horizon=8, execute=4, scale="asinh",
                                asinh_scale=0.02, time_to_go=True, speaking=True,
                                feedback=False, servo_omega=20.0)
    assert d.ibc == {"langevin.num_iterations": 10, "langevin.stepsize_init": 1.0,
                     "langevin.noise_scale": 0.3, "langevin.delta_action_clip": 0.5,
                     "chains.fraction_near_expert": 0.5, "chains.near_expert_std": 0.02,
                     "ibc.num_counter_examples": 16, "inference.coherence": 2.0,
                     "inference.average": 16}
    assert set(gaze.DEFAULT_DESIGNS) == set(gaze.SCHEDULES)
    for schedule, default in (("run", "decisive"), ("table", "decisive_medoid_mode"),
                              ("original", "decisive_medoid_mode")):
        designs = gaze.get_config(schedule).task.designs
        assert designs == gaze.DEFAULT_DESIGNS[schedule]
        assert gaze_designs.names(designs) == ["paper", default]
    # Every override names a field the IBC config has.
    gaze_designs.apply(gaze.get_config("table").ibc, d.ibc)


def test_the_spread_sampler_is_near_expert_with_no_chain_near_the_expert():
    spread, near = gaze_designs.SAMPLERS["spread"], gaze_designs.SAMPLERS["near_expert"]
    assert spread["chains.fraction_near_expert"] == 0.0 < near["chains.fraction_near_expert"]
    drop = ("chains.fraction_near_expert", "chains.near_expert_std")
    assert ({k: v for k, v in spread.items() if k not in drop}
            == {k: v for k, v in near.items() if k not in drop})
    d, base = gaze_designs.get("decisive_medoid_spread"), gaze_designs.get("decisive_medoid_mode")
    assert d.gaze == base.gaze and d.recipe.sampler == "spread"
    config = gaze_designs.apply(gaze.get_config("table").ibc, d.ibc)
    assert config.chains.fraction_near_expert == 0.0 and config.ibc.num_counter_examples == 16


@pytest.mark.parametrize("base_name", ["facilitator", "decisive"])
def test_ablations_swap_one_part_each(base_name):
    base = gaze_designs.DESIGNS[base_name]
    ablations = gaze_designs.ablations(base_name)
    assert len(ablations) == sum(len(v) for v in gaze_designs.ABLATIONS[base_name].values())
    for name, recipe in ablations.items():
        changed = {f.name for f in dataclasses.fields(recipe)
                   if getattr(recipe, f.name) != getattr(base, f.name)}
        part = name.split("-")[1]
        assert part in changed and (len(changed) == 1 or changed == {part, "execution"})
        gaze_designs.get(name)  # resolves to a valid GazeDesign


def test_no_dead_parts():
    """Every preset of every part is used by a named design or a generated ablation (the
    registry holds nothing that no default, result or test reaches)."""
    used = {(part, getattr(r, part)) for r in gaze_designs.all_designs().values()
            for part in gaze_designs.PARTS}
    for part, registry in gaze_designs.PARTS.items():
        for preset in registry:
            assert (part, preset) in used, (part, preset)


def test_unknown_designs_and_parts_are_named():
    with pytest.raises(UserError, match="unknown design 'nope'"):
        gaze_designs.get("nope")
    with pytest.raises(UserError, match=r"design part cues='loud' is unknown"):
        gaze_designs.Recipe("per_frame_change", "loud", "original", "argmin", "every_step")
    with pytest.raises(UserError, match="lists no design"):
        gaze_designs.names(" , ")
