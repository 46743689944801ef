"""How a trained agent acts on the gaze task under a design: the batch policy the rollouts run.

`design_policy(design, agent, state)` plans `agent.act(history) → decode` chunks of H steps,
executes `design.execute` of them per plan (temporal ensembling with `design.ensemble`) and hands
the env one step's change or world setpoint (rad). The paper's design (H = k = 1, change, linear)
is `rollout.agent_policy` itself.

IBC inference options it honours: `inference.warm_start` starts each re-plan's chains around the
previous plan advanced by `execute` steps (`rollout.shift_plan`), the first plan cold;
`inference.coherence` prefers, among the samples, the plan nearest that one; `inference.average`
= m > 1 makes a plan the (weighted) mean of its m best samples, decoded (rad) first.
"""

from __future__ import annotations

import jax.numpy as jnp

from ibc_jax import rollout
from ibc_jax.tasks.gaze.design import GazeDesign, decode, encode


def design_policy(design: GazeDesign, agent, agent_state) -> rollout.Policy:
    """The batch policy of a trained `IBCAgent` / `MSEAgent` under `design` (module doc)."""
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
