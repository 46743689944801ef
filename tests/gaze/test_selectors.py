"""Selectors made of trained models (`ibc_jax.tasks.gaze.selectors`): the *when* model's
rate, the on-line rate control, the *where* agent in the head's frame."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.tasks.gaze import live, selectors
from tests.gaze.live_helpers import A, B, feature_rows, final_state, stream_of


class _ConstantHazard:
    """A stand-in for a trained *when* agent: the same probability on every tick."""

    def __init__(self, p):
        self.p = p

    def act(self, state, feat, key=None):
        return jnp.full((1,), self.p, jnp.float32)


def test_the_hazard_selector_fires_at_the_when_models_rate_and_asks_where_only_then():
    """With a constant hazard p and a *where* model alternating between A and B, a shift
    starts on a fraction p of the fixating ticks (binomial, 4 σ), every firing tick launches
    one, and the *where* model is asked exactly once per shift."""
    alternate = live.Selector(
        init=lambda key, feat: jnp.zeros((), jnp.int32),
        propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B), jnp.asarray(A))
                                      .astype(jnp.float32), c + 1))
    cfg = live.LiveConfig(target="hazard", min_dwell_s=0.0)
    t = 6000
    for p in (0.02, 0.1):
        selector = selectors.hazard_selector(alternate, _ConstantHazard(p), None)
        stream = stream_of(np.broadcast_to(A, (t, 2)))
        runner = live.session_runner(cfg, lambda _, s=selector: s)
        out = runner(None, stream, jax.random.key(1))
        fixating = int((~out["shifting"]).sum() + out["launched"].sum())
        n = int(out["launched"].sum())
        sigma = np.sqrt(fixating * p * (1 - p))
        assert abs(n - p * fixating) <= 4 * sigma, (p, n, fixating)
        # The where model's carry counts its calls: one per launched shift (the same run:
        # the runner's keys).
        assert int(final_state(cfg, selector, stream, jax.random.key(1)).selector[0]) == n


def test_rate_control_holds_the_launch_rate_whatever_the_starting_gain():
    """Started at a gain 3× too low or too high, the on-line rate control brings the launches
    per fixating tick to `launch_rate` (within 15 % over the last two thirds of the run, three
    keys), where the same gains left fixed miss it by a factor of 2 or more."""
    alternate = live.Selector(
        init=lambda key, feat: jnp.zeros((), jnp.int32),
        propose=lambda c, feat, key: (jnp.where(c % 2 == 0, jnp.asarray(B), jnp.asarray(A))
                                      .astype(jnp.float32), c + 1))
    rate, p, t = 0.03, 0.03, 15000
    cfg = live.LiveConfig(target="hazard", min_dwell_s=0.0, launch_rate=rate, rate_tau_s=5.0)
    assert cfg.rate_control is not None and live.LiveConfig(target="hazard").rate_control is None
    stream = stream_of(np.broadcast_to(A, (t, 2)))

    def launch_rate(gain, control, key):
        selector = selectors.hazard_selector(alternate, _ConstantHazard(p), None, gain, control)
        out = live.session_runner(cfg, lambda _, s=selector: s)(None, stream, key)
        late = slice(t // 3, None)
        launched = out["launched"][late]
        return launched.sum() / ((~out["shifting"][late]).sum() + launched.sum())

    for gain in (1 / 3, 3.0):
        fixed = launch_rate(gain, None, jax.random.key(0))
        assert abs(np.log(fixed / rate)) > np.log(2), (gain, fixed)
        for k in range(3):
            held = launch_rate(gain, cfg.rate_control, jax.random.key(k))
            assert abs(held - rate) <= 0.15 * rate, (gain, k, held)


def test_face_candidates_with_warm_started_inference_are_refused():
    from types import SimpleNamespace

    warm = SimpleNamespace(config=SimpleNamespace(
        inference=SimpleNamespace(warm_start=object(), coherence=0.0)))
    with pytest.raises(ValueError, match="face_candidates"):
        selectors.agent_selector(warm, None, face_candidates=True)
    selectors.agent_selector(warm, None)          # without them: fine


def test_a_head_frame_selector_turns_the_agents_shift_into_a_world_target():
    """An agent that proposes its input's first face lands on that face in the world from
    any head position (the features it sees are the head's); one that proposes a constant
    c moves the head by c in the head frame and to c in the world frame."""
    from types import SimpleNamespace

    def stub(act):
        return SimpleNamespace(config=SimpleNamespace(), act=act)

    first_face = stub(lambda state, feat, key: live.LIVE_LAYOUT.get(feat, "faces")[:2])
    shift = jnp.asarray([0.2, -0.05], jnp.float32)
    constant_shift = stub(lambda state, feat, key: shift)
    rng = np.random.default_rng(1)
    faces = rng.uniform(-1.5, 1.5, (1, 5, 2))
    for gaze in ([0.0, 0.0], [0.7, -0.3], [-1.1, 0.2]):
        feat = jnp.asarray(feature_rows(np.array([gaze]), faces, np.ones((1, 5)))[0])
        key = jax.random.key(0)
        for frame in ("world", "head"):
            sel = selectors.agent_selector(first_face, None, where_frame=frame)
            target, _ = sel.propose(sel.init(key, feat), feat, key)
            np.testing.assert_allclose(target, faces[0, 0], atol=1e-6)
        sel = selectors.agent_selector(constant_shift, None, where_frame="head")
        np.testing.assert_allclose(sel.propose(None, feat, key)[0], np.add(gaze, shift),
                                   atol=1e-6)
        sel = selectors.agent_selector(constant_shift, None)
        np.testing.assert_allclose(sel.propose(None, feat, key)[0], shift, atol=1e-6)
