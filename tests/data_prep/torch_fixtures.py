"""Test helpers: write PyTorch-zip state_dicts without torch; NumPy reference L2CS forward."""
from __future__ import annotations

import collections
import contextlib
import io
import pickle
import pickletools
import sys
import types
import zipfile

import numpy as np

_DTYPE_TO_STORAGE = {np.dtype(np.float32): "FloatStorage", np.dtype(np.int64): "LongStorage",
                     np.dtype(np.float64): "DoubleStorage"}


@contextlib.contextmanager
def _fake_torch_modules():
    """Temporarily register stand-in `torch` / `torch._utils` modules so that pickle emits the
    globals torch uses (`torch._utils._rebuild_tensor_v2`, `torch.FloatStorage`, ...)."""
    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    torch_mod = types.ModuleType("torch")
    utils_mod = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*a):  # never called in tests: the reader has its own
        raise AssertionError("stand-in called")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils_mod._rebuild_tensor_v2 = _rebuild_tensor_v2
    for name in set(_DTYPE_TO_STORAGE.values()):
        cls = type(name, (), {"__module__": "torch"})
        setattr(torch_mod, name, cls)
    torch_mod._utils = utils_mod
    sys.modules["torch"], sys.modules["torch._utils"] = torch_mod, utils_mod
    try:
        yield torch_mod, utils_mod
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


class _Storage:
    def __init__(self, key, stype, numel):
        self.key, self.stype, self.numel = key, stype, numel


class _Tensor:
    def __init__(self, rebuild, storage, offset, size, stride):
        self.args = (rebuild, storage, offset, size, stride)

    def __reduce__(self):
        rebuild, storage, offset, size, stride = self.args
        return rebuild, (storage, offset, size, stride, False, collections.OrderedDict())


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            return ("storage", obj.stype, obj.key, "cpu", obj.numel)
        return None


def write_torch_zip(path, state_dict, prefix="archive", module_prefix=False, layouts=None):
    """Write `state_dict` ({key: ndarray}) in torch's zip layout.

    layouts: optional {key: 'fortran' | ('offset', k)} to store a tensor transposed in its
    storage (column-major strides) or after k padding elements (storage offset k).
    """
    layouts = layouts or {}
    blobs = {}
    with _fake_torch_modules() as (torch_mod, utils_mod):
        od = collections.OrderedDict()
        for i, (k, v) in enumerate(state_dict.items()):
            v = np.ascontiguousarray(v)
            stype = getattr(torch_mod, _DTYPE_TO_STORAGE[v.dtype])
            size = v.shape
            stride = tuple(s // v.itemsize for s in v.strides) if v.ndim else ()
            offset = 0
            flat = v.ravel()
            lay = layouts.get(k)
            if lay == "fortran":
                flat = np.asfortranarray(v).ravel(order="F")
                stride = tuple(int(np.prod(v.shape[:d])) for d in range(v.ndim))
            elif isinstance(lay, tuple) and lay[0] == "offset":
                offset = lay[1]
                flat = np.concatenate([np.full(offset, 7, v.dtype), flat])
            blobs[str(i)] = flat.astype(flat.dtype.newbyteorder("<")).tobytes()
            st = _Storage(str(i), stype, flat.size)
            od[("module." if module_prefix else "") + k] = _Tensor(
                utils_mod._rebuild_tensor_v2, st, offset, size, stride)
        buf = io.BytesIO()
        _Pickler(buf, protocol=2).dump(od)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr(f"{prefix}/data.pkl", buf.getvalue())
        zf.writestr(f"{prefix}/byteorder", "little")
        for key, b in blobs.items():
            zf.writestr(f"{prefix}/data/{key}", b)
        zf.writestr(f"{prefix}/version", "3\n")


def random_l2cs_state_dict(rng, blocks, widths, stem, expansion, bins, with_extras=True):
    """Random torchvision-layout L2CS state_dict (NumPy, float32 / int64)."""
    sd = {}

    def conv(name, o, i, k):
        sd[f"{name}.weight"] = (rng.standard_normal((o, i, k, k)) * np.sqrt(2.0 / (i * k * k))
                                ).astype(np.float32)

    def bn(name, c):
        sd[f"{name}.weight"] = rng.uniform(0.5, 1.5, c).astype(np.float32)
        sd[f"{name}.bias"] = rng.uniform(-0.2, 0.2, c).astype(np.float32)
        sd[f"{name}.running_mean"] = rng.uniform(-0.2, 0.2, c).astype(np.float32)
        sd[f"{name}.running_var"] = rng.uniform(0.5, 2.0, c).astype(np.float32)
        if with_extras:
            sd[f"{name}.num_batches_tracked"] = np.array(100, np.int64)

    conv("conv1", stem, 3, 7)
    bn("bn1", stem)
    cin = stem
    for li, (nb, w) in enumerate(zip(blocks, widths, strict=False), start=1):
        for b in range(nb):
            p = f"layer{li}.{b}"
            conv(f"{p}.conv1", w, cin, 1)
            bn(f"{p}.bn1", w)
            conv(f"{p}.conv2", w, w, 3)
            bn(f"{p}.bn2", w)
            conv(f"{p}.conv3", w * expansion, w, 1)
            bn(f"{p}.bn3", w * expansion)
            if b == 0:
                conv(f"{p}.downsample.0", w * expansion, cin, 1)
                bn(f"{p}.downsample.1", w * expansion)
            cin = w * expansion
    for head in ("fc_yaw_gaze", "fc_pitch_gaze"):
        sd[f"{head}.weight"] = (rng.standard_normal((bins, cin)) * 0.3).astype(np.float32)
        sd[f"{head}.bias"] = (rng.standard_normal(bins) * 0.1).astype(np.float32)
    if with_extras:
        sd["fc_finetune.weight"] = rng.standard_normal((3, cin + 3)).astype(np.float32)
        sd["fc_finetune.bias"] = np.zeros(3, np.float32)
    return sd


# ---------------- independent NumPy forward pass (NCHW, torch semantics) ----------------

def _conv(x, w, stride=1, pad=0):
    n, c, h, wd = x.shape
    o, _, kh, kw = w.shape
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    win = np.lib.stride_tricks.sliding_window_view(xp, (kh, kw), axis=(2, 3))
    win = win[:, :, ::stride, ::stride]
    return np.einsum("nchwij,ocij->nohw", win, w, optimize=True)


def _bn(x, sd, name, eps=1e-5):
    g = sd[f"{name}.weight"][None, :, None, None]
    b = sd[f"{name}.bias"][None, :, None, None]
    m = sd[f"{name}.running_mean"][None, :, None, None]
    v = sd[f"{name}.running_var"][None, :, None, None]
    return (x - m) / np.sqrt(v + eps) * g + b


def _maxpool(x):
    xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    win = np.lib.stride_tricks.sliding_window_view(xp, (3, 3), axis=(2, 3))[:, :, ::2, ::2]
    return win.max(axis=(-1, -2))


def numpy_l2cs_forward(sd, x_nhwc, blocks):
    """Reference forward: x (N, H, W, 3) float -> (yaw_logits, pitch_logits)."""
    relu = lambda t: np.maximum(t, 0)
    x = np.transpose(x_nhwc.astype(np.float64), (0, 3, 1, 2))
    x = relu(_bn(_conv(x, sd["conv1.weight"], 2, 3), sd, "bn1"))
    x = _maxpool(x)
    for li, nb in enumerate(blocks, start=1):
        for b in range(nb):
            p = f"layer{li}.{b}"
            s = 2 if (b == 0 and li > 1) else 1
            out = relu(_bn(_conv(x, sd[f"{p}.conv1.weight"]), sd, f"{p}.bn1"))
            out = relu(_bn(_conv(out, sd[f"{p}.conv2.weight"], s, 1), sd, f"{p}.bn2"))
            out = _bn(_conv(out, sd[f"{p}.conv3.weight"]), sd, f"{p}.bn3")
            if f"{p}.downsample.0.weight" in sd:
                x = _bn(_conv(x, sd[f"{p}.downsample.0.weight"], s), sd, f"{p}.downsample.1")
            x = relu(out + x)
    feat = x.mean(axis=(2, 3))
    heads = [feat @ sd[f"{h}.weight"].T + sd[f"{h}.bias"] for h in ("fc_yaw_gaze", "fc_pitch_gaze")]
    return heads[0], heads[1]


# ---------------- hand-built (possibly malicious) checkpoints, opcode by opcode ----------------

def pickle_fragment(obj) -> bytes:
    """Protocol-2 opcodes that push `obj` (plain data only: ints, str, tuples, dicts)."""
    return pickletools.optimize(pickle.dumps(obj, protocol=2))[2:-1]


def op_global(module: str, name: str) -> bytes:
    return b"c" + f"{module}\n{name}\n".encode()


def op_build(state) -> bytes:
    """BUILD with `state` on the object on top of the stack."""
    return pickle_fragment(state) + pickle.BUILD


def raw_storage(key, numel, stype="FloatStorage", build=b"", type_build=b"") -> bytes:
    """Persistent id ('storage', torch.<stype>, key, 'cpu', numel) -> the storage object.
    `type_build` is applied to the storage type global, `build` to the loaded storage."""
    return (pickle.MARK + pickle_fragment("storage") + op_global("torch", stype) + type_build
            + pickle_fragment(str(key)) + pickle_fragment("cpu") + pickle_fragment(numel)
            + pickle.TUPLE + pickle.BINPERSID + build)


def raw_tensor(storage: bytes, offset, size, stride, build=b"") -> bytes:
    """torch._utils._rebuild_tensor_v2(storage, offset, size, stride, False, OrderedDict())."""
    return (op_global("torch._utils", "_rebuild_tensor_v2") + pickle.MARK + storage
            + pickle_fragment(offset) + pickle_fragment(tuple(size))
            + pickle_fragment(tuple(stride)) + pickle.NEWFALSE
            + op_global("collections", "OrderedDict") + pickle.EMPTY_TUPLE + pickle.REDUCE
            + pickle.TUPLE + pickle.REDUCE + build)


def raw_state_dict_pickle(entries, build=b"") -> bytes:
    """OrderedDict of {key: raw_tensor bytes} (`build` applied to the dict, as torch does for
    `_metadata`)."""
    out = (b"\x80\x02" + op_global("collections", "OrderedDict") + pickle.EMPTY_TUPLE
           + pickle.REDUCE + build + pickle.MARK)
    for k, t in entries.items():
        out += pickle_fragment(k) + t
    return out + pickle.SETITEMS + pickle.STOP


def write_raw_torch_zip(path, pkl: bytes, storages: dict, prefix="archive",
                        compress_storages=False) -> None:
    """A torch-layout zip from a hand-built pickle and {key: raw bytes} storage records."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr(f"{prefix}/data.pkl", pkl)
        zf.writestr(f"{prefix}/byteorder", "little")
        for key, b in storages.items():
            zf.writestr(f"{prefix}/data/{key}", b,
                        zipfile.ZIP_DEFLATED if compress_storages else zipfile.ZIP_STORED)
        zf.writestr(f"{prefix}/version", "3\n")
