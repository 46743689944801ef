"""L2CS-Net gaze estimator in Flax (inference only).

Architecture (torchvision ResNet layout): conv1 7x7/2 (pad 3) -> BN -> ReLU -> maxpool 3x3/2
(pad 1, -inf) -> Bottleneck stages (stride on the 3x3 conv; downsample = 1x1 conv + BN on the
first block of a stage) -> global average pool -> two linear heads `fc_yaw_gaze`,
`fc_pitch_gaze` (features -> bins). BatchNorm uses running statistics (eps 1e-5).

Input: NHWC float32 images, normalised as in `preprocess` (448x448 for the real model).
Output: (yaw_logits, pitch_logits), each (N, bins). Convention of this project: the head named
`fc_yaw_gaze` gives yaw (the authors' demo unpacks the two the other way round).
Decoded angles are L2CS crop-frame gaze in radians (yaw > 0 = toward image-left, pitch > 0 up).
"""
from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import cv2
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

FACES = "faces"  # the mesh axis faces are split over
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class BinSpec:
    """Gaze angle bins: angle_deg = width_deg * E[i] - offset_deg."""

    num_bins: int
    width_deg: float
    offset_deg: float


GAZE360 = BinSpec(90, 4.0, 180.0)
MPIIGAZE = BinSpec(28, 3.0, 42.0)


@dataclasses.dataclass(frozen=True)
class L2CSArch:
    """Trunk sizes. `full()` is ResNet-50; tests use small variants."""

    blocks: tuple[int, ...] = (3, 4, 6, 3)
    widths: tuple[int, ...] = (64, 128, 256, 512)
    stem_width: int = 64
    expansion: int = 4
    num_bins: int = 90
    image_size: int = 448

    @staticmethod
    def full(bins: BinSpec = GAZE360) -> L2CSArch:
        return L2CSArch(num_bins=bins.num_bins)

    @staticmethod
    def tiny(bins: BinSpec = GAZE360) -> L2CSArch:
        """1 block per stage, widths (4, 8, 8, 16), 64x64 input: for tests only."""
        return L2CSArch(blocks=(1, 1, 1, 1), widths=(4, 8, 8, 16), stem_width=8,
                        num_bins=bins.num_bins, image_size=64)


def _bn(name: str) -> nn.BatchNorm:
    return nn.BatchNorm(use_running_average=True, epsilon=1e-5, momentum=0.9, name=name)


class Conv1x1(nn.Module):
    """A 1x1 convolution (no bias, 'SAME' padding) computed as one matrix product over the
    channels: XLA:CPU runs a dot near its matmul rate but a 1x1 `conv_general_dilated` at about
    half of it. Same parameter as `nn.Conv(features, (1, 1))`: `kernel` (1, 1, in, out), same
    init, so checkpoints convert unchanged."""

    features: int
    stride: int = 1

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (1, 1, x.shape[-1], self.features), jnp.float32)
        if self.stride > 1:
            x = x[:, ::self.stride, ::self.stride, :]
        return jnp.dot(x, kernel[0, 0])


class Bottleneck(nn.Module):
    """torchvision Bottleneck: 1x1 -> 3x3 (stride) -> 1x1 (x expansion), residual add."""

    width: int
    stride: int
    expansion: int
    downsample: bool

    @nn.compact
    def __call__(self, x):
        out = Conv1x1(self.width, name="conv1")(x)
        out = nn.relu(_bn("bn1")(out))
        out = nn.Conv(self.width, (3, 3), strides=(self.stride, self.stride),
                      padding=((1, 1), (1, 1)), use_bias=False, name="conv2")(out)
        out = nn.relu(_bn("bn2")(out))
        out = Conv1x1(self.width * self.expansion, name="conv3")(out)
        out = _bn("bn3")(out)
        if self.downsample:
            x = Conv1x1(self.width * self.expansion, self.stride, name="downsample_conv")(x)
            x = _bn("downsample_bn")(x)
        return nn.relu(out + x)


class L2CS(nn.Module):
    """L2CS-Net: (N, S, S, 3) normalised images -> (yaw_logits, pitch_logits) (N, bins) each."""

    arch: L2CSArch

    @nn.compact
    def __call__(self, x):
        a = self.arch
        x = nn.Conv(a.stem_width, (7, 7), strides=(2, 2), padding=((3, 3), (3, 3)),
                    use_bias=False, name="conv1")(x)
        x = nn.relu(_bn("bn1")(x))
        x = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-jnp.inf)
        x = nn.max_pool(x, (3, 3), strides=(2, 2), padding="VALID")
        in_ch = a.stem_width
        for li, (nb, w) in enumerate(zip(a.blocks, a.widths, strict=True)):
            for b in range(nb):
                stride = 2 if (b == 0 and li > 0) else 1
                down = b == 0 and (stride != 1 or in_ch != w * a.expansion)
                x = Bottleneck(w, stride, a.expansion, down, name=f"layer{li + 1}_{b}")(x)
                in_ch = w * a.expansion
        feat = jnp.mean(x, axis=(1, 2))
        yaw = nn.Dense(a.num_bins, name="fc_yaw_gaze")(feat)
        pitch = nn.Dense(a.num_bins, name="fc_pitch_gaze")(feat)
        return yaw, pitch


# ---------------------------------------------------------------- inference fast path
# `L2CS` above is the plain reference (it mirrors torchvision, and the tests compare it with a
# NumPy forward). For inference the estimator folds each BatchNorm into the convolution in
# front of it once, at load time, and runs `folded_forward`: conv -> + bias -> ReLU, with no
# per-call normalisation arithmetic, the 1x1 convolutions as dots over channels, the two
# branch biases of a residual block summed into one, the stride-1 3x3 convolutions of stages
# 2-4 by Winograd's F(2x2, 3x3), and the global average pool as a dot.

# Stages (1-based) whose stride-1 3x3 convolutions run as Winograd F(2x2, 3x3): per face on
# 2 cores as devices (docs/video.md) 56x56x128: 4.6 -> 4.1 ms, 28x28x256: 5.0 -> 2.9 ms,
# 14x14x512: 6.0 -> 3.6 ms; at 112x112x64 the transforms' memory traffic loses (5.2 -> 7.4 ms).
WINOGRAD_STAGES = (2, 3, 4)
# F(2x2, 3x3) (Lavin & Gray 2016): Y = A^T [(G g G^T) * (B^T d B)] A for a 4x4 input tile d,
# a 3x3 filter g and a 2x2 output tile Y (cross-correlation, as lax.conv_general_dilated).
_WINOGRAD_G = np.array([[1, 0, 0], [.5, .5, .5], [.5, -.5, .5], [0, 0, 1]], np.float32)


def winograd_kernel(w):
    """3x3 kernel (3, 3, in, out) -> its F(2x2, 3x3) transform (16, in, out): U = G w G^T per
    (in, out) pair, the 4x4 tile flattened row-major."""
    u = jnp.einsum("ai,ijco,bj->abco", _WINOGRAD_G, w, _WINOGRAD_G,
                   precision=jax.lax.Precision.HIGHEST)
    return u.reshape(16, *w.shape[2:])


def conv3x3_winograd(x, u):
    """3x3 / stride 1 / pad 1 convolution of x (N, H, W, in) with a kernel transformed by
    `winograd_kernel` (16, in, out) -> (N, H, W, out): 16 (N*H*W/4, in) x (in, out) matrix
    products on 2x2 output tiles instead of 9 per pixel (2.25x fewer multiplications). Odd H or
    W get one more zero row / column, cropped from the result. Equal to the direct
    convolution up to f32 rounding (relative error ~1e-6)."""
    n, h, w, c = x.shape
    th, tw = -(-h // 2), -(-w // 2)
    xp = jnp.pad(x, ((0, 0), (1, 1 + 2 * th - h), (1, 1 + 2 * tw - w), (0, 0)))
    # Input transform V = B^T d B, rows then columns, on strided views of the padded input:
    # row r of every tile is xp[:, r::2] (tiles overlap by two rows).
    r = [xp[:, i:i + 2 * th:2] for i in range(4)]
    v = []
    for t in (r[0] - r[2], r[1] + r[2], r[2] - r[1], r[1] - r[3]):
        q = [t[:, :, j:j + 2 * tw:2] for j in range(4)]
        v += [q[0] - q[2], q[1] + q[2], q[2] - q[1], q[1] - q[3]]
    v = jnp.stack(v).reshape(16, n * th * tw, c)
    m = jax.lax.dot_general(v, u, (((2,), (1,)), ((0,), (0,))))
    m = m.reshape(4, 4, n, th, tw, u.shape[-1])
    # Output transform Y = A^T M A, A^T = [[1, 1, 1, 0], [0, 1, -1, -1]].
    rows = (m[0] + m[1] + m[2], m[1] - m[2] - m[3])
    y = jnp.stack([jnp.stack([a[0] + a[1] + a[2], a[1] - a[2] - a[3]], -2) for a in rows], 2)
    return y.reshape(n, 2 * th, 2 * tw, -1)[:, :h, :w]


def _fold(kernel, bn_params, bn_stats, eps: float = 1e-5):
    """Conv kernel (..., in, out) and its BatchNorm -> (kernel * s, beta - mean * s) with
    s = gamma / sqrt(var + eps) per output channel: conv(x, k') + b' == BN(conv(x, k))."""
    s = bn_params["scale"] / jnp.sqrt(bn_stats["var"] + eps)
    return kernel * s, bn_params["bias"] - bn_stats["mean"] * s


def fold_batchnorm(variables, arch: L2CSArch, winograd_stages=WINOGRAD_STAGES) -> dict:
    """Flax variables {'params', 'batch_stats'} of `L2CS(arch)` -> the folded parameter tree
    `folded_forward` reads (f32; computed once, e.g. when the estimator is built):

      stem: {w (7, 7, 3, stem), b (stem,)};  layer{l}_{b}: {w1 (in, width), b1, w2 (3, 3,
      width, width) or, for the stride-1 blocks of `winograd_stages` (default
      `WINOGRAD_STAGES`; `()` on accelerators, whose libraries pick their own), u2 (16, width, width)
      (`winograd_kernel`), b2, w3 (width, out), b3 (out,) [+ wd (in, out)]} where b3 already
      holds the downsample BatchNorm's shift; heads: {w (feat, 2 * bins), b (2 * bins,)}.
    """
    p, st = variables["params"], variables["batch_stats"]
    out = {}
    out["stem"] = dict(zip(("w", "b"), _fold(p["conv1"]["kernel"], p["bn1"], st["bn1"]),
                           strict=True))
    for li, nb in enumerate(arch.blocks):
        for b in range(nb):
            name = f"layer{li + 1}_{b}"
            bp, bs = p[name], st[name]
            w1, b1 = _fold(bp["conv1"]["kernel"][0, 0], bp["bn1"], bs["bn1"])
            w2, b2 = _fold(bp["conv2"]["kernel"], bp["bn2"], bs["bn2"])
            w3, b3 = _fold(bp["conv3"]["kernel"][0, 0], bp["bn3"], bs["bn3"])
            blk = {"w1": w1, "b1": b1, "w2": w2, "b2": b2, "w3": w3, "b3": b3}
            if _block_stride(li, b) == 1 and li + 1 in winograd_stages:
                blk["u2"] = winograd_kernel(blk.pop("w2"))
            if "downsample_conv" in bp:
                wd, bd = _fold(bp["downsample_conv"]["kernel"][0, 0], bp["downsample_bn"],
                               bs["downsample_bn"])
                blk["wd"], blk["b3"] = wd, b3 + bd
            out[name] = blk
    out["heads"] = {
        "w": jnp.concatenate([p["fc_yaw_gaze"]["kernel"], p["fc_pitch_gaze"]["kernel"]], 1),
        "b": jnp.concatenate([p["fc_yaw_gaze"]["bias"], p["fc_pitch_gaze"]["bias"]])}
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), out)


def _conv(x, w, stride: int, pad: int):
    return jax.lax.conv_general_dilated(x, w, (stride, stride), ((pad, pad), (pad, pad)),
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


def _max_pool_3x3_s2(x):
    """3x3 / stride 2 max-pool with 1 pixel of padding, (N, H, W, C) -> (N, H/2, W/2, C).
    The input is post-ReLU (>= 0), so zero padding equals torch's -inf padding."""
    x = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    return jax.lax.reduce_window(x, 0.0, jax.lax.max, (1, 3, 3, 1), (1, 2, 2, 1), "VALID")


def _block_stride(stage: int, block: int) -> int:
    """Stride of block `block` of stage `stage` (both 0-based): 2 on the first block of stages
    2-4 (torchvision puts it on the 3x3 convolution)."""
    return 2 if (block == 0 and stage > 0) else 1


def _bottleneck(blk: dict, x, stride: int):
    """One folded Bottleneck, (N, H, W, in) -> (N, H/stride, W/stride, out)."""
    h = jax.nn.relu(jnp.dot(x, blk["w1"]) + blk["b1"])
    if "u2" in blk:
        h = jax.nn.relu(conv3x3_winograd(h, blk["u2"]) + blk["b2"])
    else:
        h = jax.nn.relu(_conv(h, blk["w2"], stride, 1) + blk["b2"])
    y = jnp.dot(h, blk["w3"])
    if "wd" in blk:
        xs = x[:, ::stride, ::stride, :] if stride > 1 else x
        y = y + jnp.dot(xs, blk["wd"])
    else:
        y = y + x
    return jax.nn.relu(y + blk["b3"])


def folded_stages(folded: dict, x, arch: L2CSArch, start: int, stop: int):
    """Stages [start, stop) (0-based; stage 0 begins with the stem and max-pool) of the folded
    trunk: (N, S, S, 3) images when start == 0, else stage `start - 1`'s output -> stage
    `stop - 1`'s output (N, h, w, width * expansion)."""
    if start == 0:
        x = jax.nn.relu(_conv(x, folded["stem"]["w"], 2, 3) + folded["stem"]["b"])
        x = _max_pool_3x3_s2(x)
    for li in range(start, stop):
        for b in range(arch.blocks[li]):
            x = _bottleneck(folded[f"layer{li + 1}_{b}"], x, _block_stride(li, b))
    return x


def folded_heads(folded: dict, x, arch: L2CSArch):
    """Last stage's output (N, h, w, C) -> global average pool -> (yaw_logits, pitch_logits),
    each (N, bins)."""
    n, hh, ww, c = x.shape
    feat = jnp.dot(jnp.full((hh * ww,), 1.0 / (hh * ww), x.dtype), x.reshape(n, hh * ww, c))
    logits = jnp.dot(feat, folded["heads"]["w"]) + folded["heads"]["b"]
    return logits[:, :arch.num_bins], logits[:, arch.num_bins:]


def folded_forward(folded: dict, x, arch: L2CSArch):
    """The L2CS forward on BatchNorm-folded parameters (see `fold_batchnorm`):
    (N, S, S, 3) normalised images -> (yaw_logits, pitch_logits), each (N, bins).
    Equal to `L2CS(arch).apply(variables, x)` up to f32 rounding."""
    return folded_heads(folded, folded_stages(folded, x, arch, 0, len(arch.blocks)), arch)


def init_variables(arch: L2CSArch, key: jax.Array):
    """Random variables {'params', 'batch_stats'} for `arch` (for tests/benchmarks)."""
    x = jnp.zeros((1, arch.image_size, arch.image_size, 3), jnp.float32)
    return L2CS(arch).init(key, x)


def decode_bins(logits, bins: BinSpec = GAZE360):
    """Binned logits (..., num_bins) -> angle in radians: width * E_softmax[i] - offset (deg)."""
    logits = jnp.asarray(logits)
    if logits.shape[-1] != bins.num_bins:
        raise ValueError(f"decode_bins: expected {bins.num_bins} bins, got {logits.shape[-1]}")
    p = jax.nn.softmax(logits, axis=-1)
    idx = jnp.arange(bins.num_bins, dtype=p.dtype)
    deg = bins.width_deg * jnp.sum(p * idx, axis=-1) - bins.offset_deg
    return jnp.deg2rad(deg)


def preprocess(faces_bgr: Sequence[np.ndarray], image_size: int = 448) -> np.ndarray:
    """Face crops (list of (h, w, 3) uint8 BGR) -> (N, S, S, 3) float32 normalised RGB.

    Steps (as L2CS): BGR->RGB, resize to 224x224, then to S x S, /255, ImageNet mean/std.
    """
    out = np.empty((len(faces_bgr), image_size, image_size, 3), np.float32)
    for i, f in enumerate(faces_bgr):
        if f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"preprocess: face {i} must be HxWx3 BGR, got shape {f.shape}")
        rgb = cv2.cvtColor(f, cv2.COLOR_BGR2RGB)
        rgb = cv2.resize(rgb, (224, 224), interpolation=cv2.INTER_LINEAR)
        if image_size != 224:
            rgb = cv2.resize(rgb, (image_size, image_size), interpolation=cv2.INTER_LINEAR)
        out[i] = (rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return out


@functools.lru_cache(maxsize=8)
def make_predict(arch: L2CSArch, bins: BinSpec, mesh: Mesh, per_face: bool = True):
    """Jitted predict(folded, images (N,S,S,3)) -> (yaw_rad, pitch_rad), each (N,), where
    `folded = fold_batchnorm(variables, arch)`.

    `per_face`: the stem and stages 1-3 take one face at a time (what XLA:CPU runs fastest,
    below); False: every layer takes the device's whole share of the batch (accelerators).

    The faces are split evenly over the devices of `mesh` (1-D, axis `faces`, see
    `faces_mesh`; N must divide by its size) and the folded parameters are replicated: on
    a CPU whose cores are devices (`ibc_jax.devices.use_cpu_cores_as_devices`) each core runs
    its own faces.
    Memoised on the (frozen, hashable) arch / bins / mesh, so repeated pipeline runs in one
    process reuse the compiled function instead of recompiling.
    """

    def predict_shard(folded, images):
        # Stem and stages 1-3 one face at a time (lax.map) inside the one call: a single
        # face's activations (~70 MB at 448 x 448) stay in cache far better than a batch's,
        # and the call's scratch memory is touched once for the whole batch (~10 % faster on
        # XLA:CPU than the whole batch at once). Stage 4 then runs on all the faces at once:
        # its 14 x 14 maps make matrix products of 49 (Winograd) or 196 rows per face, too
        # few alone (5 % faster per face with 4 faces per device, docs/video.md).
        if not per_face:
            yaw_l, pitch_l = folded_forward(folded, images, arch)
            return decode_bins(yaw_l, bins), decode_bins(pitch_l, bins)
        last = len(arch.blocks) - 1
        x = jax.lax.map(lambda im: folded_stages(folded, im[None], arch, 0, last)[0], images)
        yaw_l, pitch_l = folded_heads(folded, folded_stages(folded, x, arch, last, last + 1),
                                      arch)
        return decode_bins(yaw_l, bins), decode_bins(pitch_l, bins)

    faces, replicated = NamedSharding(mesh, P(FACES)), NamedSharding(mesh, P())
    sharded = jax.shard_map(predict_shard, mesh=mesh, in_specs=(P(), P(FACES)),
                            out_specs=(P(FACES), P(FACES)))
    return jax.jit(sharded, in_shardings=(replicated, faces), out_shardings=(faces, faces))


def faces_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh named `faces` over `devices` (default: the default backend's local devices:
    every CPU device, or the accelerators when there are some)."""
    return Mesh(np.asarray(list(devices) if devices is not None else jax.local_devices()),
                (FACES,))


class GazeEstimator:
    """Batched L2CS inference with a fixed batch size (pads, so one compilation), data-parallel
    over the devices of `mesh` (default `faces_mesh()`): the batch size is rounded up to a
    multiple of the device count, and each device runs batch / devices faces per call.
    BatchNorm is folded into the convolutions once, here (`fold_batchnorm`). The forward is
    chosen by the mesh's platform: on CPUs the measured XLA:CPU forms (Winograd 3x3
    convolutions, faces one at a time through stages 1-3); on accelerators plain convolutions
    on the whole batch (`cpu_forms=False`; the same angles to f32 rounding)."""

    def __init__(self, arch: L2CSArch, variables, bins: BinSpec = GAZE360, batch_size: int = 8,
                 mesh: Mesh | None = None):
        if arch.num_bins != bins.num_bins:
            raise ValueError(f"arch has {arch.num_bins} bins but BinSpec has {bins.num_bins}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.mesh = mesh if mesh is not None else faces_mesh()
        self.arch, self.variables, self.bins = arch, variables, bins
        self.batch_size = -(-batch_size // self.mesh.size) * self.mesh.size
        self.cpu_forms = self.mesh.devices.flat[0].platform == "cpu"
        folded = fold_batchnorm(variables, arch, WINOGRAD_STAGES if self.cpu_forms else ())
        self.folded = jax.device_put(folded, NamedSharding(self.mesh, P()))
        self._predict = make_predict(arch, bins, self.mesh, per_face=self.cpu_forms)

    def __call__(self, faces_bgr: Sequence[np.ndarray]):
        """Face crops (BGR uint8) -> (yaw, pitch) float64 arrays (N,), crop-frame radians."""
        n = len(faces_bgr)
        yaw = np.full(n, np.nan)
        pitch = np.full(n, np.nan)
        bs = self.batch_size
        for s in range(0, n, bs):
            x = preprocess(faces_bgr[s:s + bs], self.arch.image_size)
            k = x.shape[0]
            if k < bs:
                x = np.concatenate([x, np.zeros((bs - k,) + x.shape[1:], x.dtype)])
            y, p = self._predict(self.folded, x)
            yaw[s:s + k] = np.asarray(y)[:k]
            pitch[s:s + k] = np.asarray(p)[:k]
        return yaw, pitch
