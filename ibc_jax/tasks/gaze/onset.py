"""An energy over *when*: the frame on which the human's gaze covers half of start → goal.

IBC with an exhaustive action set. The action is the crossing frame C ∈ {0, …, 49, never = 50}
(`metrics.crossing_frame`, what the timing metric compares); E(o, C) is an MLP of the design's
observation o with one output per frame. It is trained by InfoNCE with every other frame as a
counter-example, which, the counter-examples being exhaustive, is the softmax cross-entropy of
−E, weighted per pair by the squared start → goal distance (R²'s weights: where the head barely
moves, when does not matter). It is sampled exactly: p(C | o) = softmax(−E(o, ·)).

A policy acts on it with a causal stopping rule (`launch_due`): on frame k it launches a shift
whose half-way point comes `half` frames after its onset when P(C ≤ k + half | o_k) ≥ θ
(`design.onset_threshold`, `policy.shift_policy`). docs/gaze_study.md §D11 measures the
classifier alone, §D13 the policy it times.

    model, losses = fit(*training_pairs(design, train_eps), jax.random.key(0))
    p = jnp.exp(log_probs(model, observation))          # [..., NUM_CLASSES]
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import metrics, shifts
from ibc_jax.tasks.gaze.design import training_data

NUM_CLASSES = shifts.LAST_FRAME + 2          # crossing frames 0 … 49 and never (50)
# The schedule of docs/gaze_study.md §D11 (a few seconds per cell on 2 CPU cores).
STEPS = 1000
BATCH = 512
WIDTH = 256
LEARNING_RATE = 1e-3
WEIGHT_DECAY = 1e-4


class OnsetEnergy(nn.Module):
    """Energies `[..., NUM_CLASSES]` of every crossing frame from an observation `[..., D]`
    (normalised): two ReLU layers of `width`."""

    width: int = WIDTH

    @nn.compact
    def __call__(self, x):
        for _ in range(2):
            x = nn.relu(nn.Dense(self.width)(x))
        return -nn.Dense(NUM_CLASSES)(x)    # the last layer's outputs are the logits −E


class OnsetModel(struct.PyTreeNode):
    """A trained `OnsetEnergy`: its `params` and the training observations' per-feature `mean`
    and `std` `[D]` (what it normalises with)."""

    params: Any
    mean: jnp.ndarray
    std: jnp.ndarray
    width: int = struct.field(pytree_node=False, default=WIDTH)


def energies(model: OnsetModel, observation) -> jnp.ndarray:
    """`[..., NUM_CLASSES]` E(o, C) of observations `[..., D]` (as the agent sees them)."""
    x = (jnp.asarray(observation, jnp.float32) - model.mean) / model.std
    return OnsetEnergy(model.width).apply(model.params, x)


def log_probs(model: OnsetModel, observation) -> jnp.ndarray:
    """`[..., NUM_CLASSES]` log p(C | o) = log softmax(−E(o, ·))."""
    return jax.nn.log_softmax(-energies(model, observation), axis=-1)


def info_nce(energy, labels, weights) -> jnp.ndarray:
    """The mean over pairs of weights · (−log p(C* | o)), `energy [N, NUM_CLASSES]`, `labels
    [N]` (the human's C*), `weights [N]` (`fit` scales them to a mean of 1 over the training
    set): InfoNCE with every other frame a counter-example."""
    return jnp.mean(weights * optax.softmax_cross_entropy_with_integer_labels(-energy, labels))


def crossing_classes(fac: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """`[E]` int32: the human's crossing frame of `fac [E, 50, 2]` towards `goal [E, 2]` (rad;
    50: never, or the goal is the start)."""
    return metrics.crossing_frame(fac, goal).astype(np.int32)


def squared_distances(eps) -> np.ndarray:
    """`[E]` the squared start → goal distance of each episode (rad²): how much its timing
    weighs in R²."""
    return np.sum((np.asarray(eps.goal) - np.asarray(eps.fac[:, 0])) ** 2, axis=-1)


def training_pairs(design, eps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(observations [N, D], labels [N], weights [N])`, N = E · 49: the observation the agent
    of `design` sees on every frame of `eps` (`design.training_data`), the episode's crossing
    frame and its squared start → goal distance (rad²)."""
    obs = training_data(design, eps)[0]["observation"]
    steps = eps.fac.shape[1] - 1
    return (obs, np.repeat(crossing_classes(eps.fac, eps.goal), steps),
            np.repeat(squared_distances(eps), steps).astype(np.float32))


def fit(observations: np.ndarray, labels: np.ndarray, weights: np.ndarray, key,
        steps: int = STEPS, batch: int = BATCH, width: int = WIDTH
        ) -> tuple[OnsetModel, np.ndarray]:
    """`(model, losses [steps])`: AdamW on `info_nce` over minibatches of `batch` pairs drawn
    with replacement, the whole schedule one jitted `lax.scan`. `observations [N, D]`, `labels
    [N]` in [0, NUM_CLASSES), `weights [N]` ≥ 0, not all 0."""
    observations = np.asarray(observations, np.float32)
    labels, weights = np.asarray(labels), np.asarray(weights, np.float32)
    n = len(labels)
    if not (observations.ndim == 2 and len(observations) == n == len(weights) and n > 0):
        raise UserError(f"onset.fit: observations {observations.shape}, labels {labels.shape} "
                        f"and weights {weights.shape} must be [N, D], [N], [N] with N > 0")
    if labels.min() < 0 or labels.max() >= NUM_CLASSES:
        raise UserError(f"onset.fit: labels must be crossing frames in [0, {NUM_CLASSES}), got "
                        f"[{labels.min()}, {labels.max()}]")
    if not (np.all(weights >= 0) and weights.sum() > 0):
        raise UserError("onset.fit: weights must be >= 0 and not all 0 (every episode's goal "
                        "is its start: there is no shift to time)")
    mean = observations.mean(0)
    std = observations.std(0) + 1e-6
    x = jnp.asarray((observations - mean) / std)
    y, w = jnp.asarray(labels), jnp.asarray(weights / weights.mean())
    net = OnsetEnergy(width)
    k_init, k_batches = jax.random.split(key)
    params = net.init(k_init, x[:1])
    opt = optax.adamw(LEARNING_RATE, weight_decay=WEIGHT_DECAY)

    def loss(p, idx):
        return info_nce(net.apply(p, x[idx]), y[idx], w[idx])

    @jax.jit
    def run(params):
        def step(carry, k):
            p, s = carry
            idx = jax.random.randint(k, (batch,), 0, n)
            value, grads = jax.value_and_grad(loss)(p, idx)
            updates, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), value

        (p, _), losses = jax.lax.scan(step, (params, opt.init(params)),
                                      jax.random.split(k_batches, steps))
        return p, losses

    params, losses = run(params)
    return (OnsetModel(params=params, mean=jnp.asarray(mean), std=jnp.asarray(std),
                       width=width), np.asarray(losses))


def launch_due(log_p, k, half, threshold: float, xp=jnp):
    """`[E]` bool: P(C ≤ k + half | o_k) ≥ `threshold` (scalar or `[E]`), from `log_p [E,
    NUM_CLASSES]` on frame `k` (scalar) and `half [E]` (frames from a shift's onset to its
    half-way point, rounded to the nearest frame)."""
    cdf = xp.cumsum(xp.exp(log_p), axis=-1)
    c = xp.clip(k + xp.round(half), 0, NUM_CLASSES - 1).astype(xp.int32)
    return xp.take_along_axis(cdf, c[:, None], axis=-1)[:, 0] >= threshold
