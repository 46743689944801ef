"""PyTorch L2CS state_dict (NumPy arrays) -> Flax variables for `l2cs.L2CS`.

Mapping: conv `*.weight` OIHW -> `kernel` HWIO (transpose 2,3,1,0); linear `weight` (out, in)
-> `kernel` (in, out); BN weight/bias -> params scale/bias, running_mean/var -> batch_stats
mean/var; `layerL.B` -> `layerL_B`; `downsample.0`/`.1` -> `downsample_conv`/`downsample_bn`.
`num_batches_tracked` and the unused `fc_finetune.*` head are ignored.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax.traverse_util import flatten_dict, unflatten_dict

from data_prep.video import l2cs
from ibc_jax.errors import UserError

IGNORED_SUFFIXES = (".num_batches_tracked",)
IGNORED_PREFIXES = ("fc_finetune.",)


class ConversionError(UserError):
    """State dict does not fit the requested architecture."""


def _module_to_torch(name: str) -> str:
    if name.startswith("layer") and "_" in name:
        layer, block = name.split("_", 1)
        return f"{layer}.{block}"
    return {"downsample_conv": "downsample.0", "downsample_bn": "downsample.1"}.get(name, name)


def _torch_key(path: tuple[str, ...]) -> str:
    coll, *mods, leaf = path
    torch_leaf = {("params", "kernel"): "weight", ("params", "scale"): "weight",
                  ("params", "bias"): "bias", ("batch_stats", "mean"): "running_mean",
                  ("batch_stats", "var"): "running_var"}[(coll, leaf)]
    return ".".join([_module_to_torch(m) for m in mods] + [torch_leaf])


def expected_shapes(arch: l2cs.L2CSArch) -> dict[tuple[str, ...], tuple[int, ...]]:
    """Flattened Flax variable paths -> shapes for `arch` (no compute)."""
    x = jax.ShapeDtypeStruct((1, arch.image_size, arch.image_size, 3), jnp.float32)
    shapes = jax.eval_shape(lambda k, x: l2cs.L2CS(arch).init(k, x), jax.random.PRNGKey(0), x)
    return {p: tuple(v.shape) for p, v in flatten_dict(shapes).items()}


def state_dict_to_variables(state_dict: dict[str, np.ndarray], arch: l2cs.L2CSArch,
                            source: str = "state_dict"):
    """Convert a (prefix-stripped) L2CS state_dict -> {'params', 'batch_stats'} for `arch`.

    Raises ConversionError listing missing / unexpected keys and shape mismatches.
    """
    sd = {(k[7:] if k.startswith("module.") else k): v for k, v in state_dict.items()}
    shapes = expected_shapes(arch)
    wanted = {_torch_key(p): p for p in shapes}
    missing = sorted(k for k in wanted if k not in sd)
    unexpected = sorted(k for k in sd if k not in wanted and not k.endswith(IGNORED_SUFFIXES)
                        and not k.startswith(IGNORED_PREFIXES))
    if missing or unexpected:
        def _fmt(keys):
            return ", ".join(keys[:12]) + (f" ... (+{len(keys) - 12})" if len(keys) > 12 else "")
        raise ConversionError(
            f"{source}: state_dict does not match L2CS arch (blocks {arch.blocks}, widths "
            f"{arch.widths}, bins {arch.num_bins}): missing keys [{_fmt(missing)}]; "
            f"unexpected keys [{_fmt(unexpected)}]")
    flat, bad = {}, []
    for tkey, path in wanted.items():
        v = np.asarray(sd[tkey], dtype=np.float32)
        if path[-1] == "kernel":
            v = v.transpose(2, 3, 1, 0) if v.ndim == 4 else v.T
        if tuple(v.shape) != shapes[path]:
            bad.append(f"{tkey}: got {tuple(sd[tkey].shape)} -> {v.shape}, "
                       f"expected {shapes[path]}")
        flat[path] = jnp.asarray(v)
    if bad:
        raise ConversionError(f"{source}: shape mismatches: " + "; ".join(bad))
    return unflatten_dict(flat)


def load_l2cs_weights(path, arch: l2cs.L2CSArch):
    """Read a user-supplied L2CS `.pkl` (torch zip) and convert it for `arch`."""
    from data_prep.video.torch_checkpoint import load_state_dict

    return state_dict_to_variables(load_state_dict(path), arch, source=str(path))


def variables_to_state_dict(variables) -> dict[str, np.ndarray]:
    """Inverse mapping (Flax -> torch layout NumPy), used by tests and tools."""
    out = {}
    for path, v in flatten_dict(variables).items():
        v = np.asarray(v)
        if path[-1] == "kernel":
            v = v.transpose(3, 2, 0, 1) if v.ndim == 4 else v.T
        out[_torch_key(path)] = v
    return out
