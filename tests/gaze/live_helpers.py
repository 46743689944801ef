"""What the live facilitator's tests share: a recorded session by hand, a shift or two drawn
by hand, a constant selector, the tick scanned over a session."""

import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax.tasks.gaze import live
from ibc_jax.tasks.gaze.primitives import min_jerk
from ibc_jax.tasks.gaze.session import SessionStream

FPS = 30.0
A, B = np.array([0.3, -0.1]), np.array([-0.4, 0.05])


def stream_of(fac, speaking=None, faces=None, present=None):
    t = len(fac)
    faces = np.zeros((t, 5, 2)) if faces is None else faces
    present = np.zeros((t, 5)) if present is None else present
    return SessionStream(name="hand", label="teacher", fps=FPS, fac=np.asarray(fac, float),
                         fac_valid=np.ones(t), faces=faces, participants=np.zeros((t, 5, 2)),
                         present=present, gaze_valid=np.zeros((t, 5)),
                         speaking=np.zeros((t, 6)) if speaking is None else speaking)


def one_shift(t=80, onset=30, frames=12):
    """Fixation on A, a minimum-jerk shift to B over `frames` from `onset`, fixation on B."""
    tau = np.clip((np.arange(t) - onset) / frames, 0, 1)
    return A + (B - A) * min_jerk(tau)[:, None]


def constant(target):
    return live.Selector(init=lambda key, feat: jnp.zeros(()),
                         propose=lambda c, feat, key: (jnp.asarray(target, jnp.float32), c))


def run(selector, fac_start, t, cfg=None):
    cfg = live.LiveConfig() if cfg is None else cfg
    stream = stream_of(np.broadcast_to(fac_start, (t, 2)))
    return live.session_runner(cfg, lambda _: selector)(None, stream, jax.random.key(0))


def two_shifts(t=120):
    tau1 = np.clip((np.arange(t) - 30) / 10, 0, 1)
    tau2 = np.clip((np.arange(t) - 70) / 10, 0, 1)
    return A + (B - A) * min_jerk(tau1)[:, None] + (A - B) * min_jerk(tau2)[:, None]


def final_state(cfg, selector, stream, key):
    obs = live.LiveObs.from_stream(stream)
    first = jax.tree_util.tree_map(lambda x: x[0], obs)
    state = live.reset(cfg, selector, jnp.asarray(stream.fac[0], jnp.float32), first,
                       jax.random.fold_in(key, 2**31))

    def body(s, inputs):
        o, i = inputs
        return live.tick(cfg, selector, s, o, jax.random.fold_in(key, i))[0], None

    return jax.jit(lambda s: jax.lax.scan(body, s, (obs, jnp.arange(stream.num_frames)))[0])(
        state)


def feature_rows(gaze, faces, present):
    feat = np.zeros((len(gaze), live.LIVE_LAYOUT.dim), np.float32)
    for name, value in (("gaze", gaze), ("faces", faces.reshape(len(gaze), -1)),
                        ("present", present)):
        feat[:, live.LIVE_LAYOUT.slice(name)] = value
    return feat
