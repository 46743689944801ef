"""Read PyTorch zip-format `state_dict` files without torch and without running pickled code.

A torch zip checkpoint holds `<prefix>/data.pkl` (pickle protocol 2) and raw little-endian
storages `<prefix>/data/<key>`. Tensors are pickled as
    torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[, meta])
with storages as persistent ids ('storage', torch.<Type>Storage, key, location, numel).
The unpickler here allows only those globals (plus collections.OrderedDict and
torch._utils._rebuild_parameter); anything else raises `UnsafeCheckpointError` before it can be
called. Tensors become NumPy arrays built from the storage bytes with size/stride/offset.
"""
from __future__ import annotations

import collections
import io
import pickle
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ibc_jax.errors import UserError


class CheckpointError(UserError):
    """A checkpoint file that cannot be read (not zip, truncated, malformed)."""


class UnsafeCheckpointError(CheckpointError):
    """The pickle references a global outside the allow-list."""


_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
    "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
    "BFloat16Storage": "bfloat16",
}


class _StorageType:
    def __init__(self, name: str):
        self.name = name
        self.dtype = _STORAGE_DTYPES[name]


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    if not isinstance(storage, np.ndarray):
        raise CheckpointError(f"tensor storage is {type(storage).__name__}, not a storage")
    size = tuple(int(s) for s in size)
    stride = tuple(int(s) for s in stride)
    offset = int(storage_offset)
    if len(size) != len(stride) or any(s < 0 for s in size) or any(s < 0 for s in stride):
        raise CheckpointError(f"bad tensor size {size} / stride {stride}")
    if 0 in size:
        return np.zeros(size, storage.dtype)
    last = offset + sum((n - 1) * st for n, st in zip(size, stride, strict=False))
    if offset < 0 or last >= storage.size:
        raise CheckpointError(
            f"tensor (offset {offset}, size {size}, stride {stride}) exceeds its storage of "
            f"{storage.size} elements")
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=size,
                                           strides=tuple(st * item for st in stride))
    return np.array(view)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None):
    return data


_ALLOWED = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
}


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, zf: zipfile.ZipFile, prefix: str, path: str, byteorder: str):
        super().__init__(io.BytesIO(data))
        self._zf, self._prefix, self._path, self._byteorder = zf, prefix, path, byteorder
        self._storages: dict[str, np.ndarray] = {}

    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        raise UnsafeCheckpointError(
            f"{self._path}: checkpoint pickle references forbidden global '{module}.{name}'; "
            "only plain state_dict tensors are allowed")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise CheckpointError(f"{self._path}: unsupported persistent id {pid!r:.80}")
        _, stype, key, _location, numel = pid
        key = str(key)
        if key not in self._storages:
            if stype.dtype == "bfloat16":
                raise CheckpointError(f"{self._path}: bfloat16 storage '{key}' is not supported")
            name = f"{self._prefix}data/{key}"
            try:
                raw = self._zf.read(name)
            except KeyError:
                raise CheckpointError(f"{self._path}: storage entry '{name}' missing") from None
            dt = np.dtype(stype.dtype).newbyteorder("<" if self._byteorder == "little" else ">")
            n = int(numel)
            if len(raw) < n * dt.itemsize:
                raise CheckpointError(
                    f"{self._path}: storage '{name}' has {len(raw)} bytes, expected "
                    f"{n * dt.itemsize} ({n} x {dt})")
            self._storages[key] = np.frombuffer(raw, dt, count=n).astype(dt.newbyteorder("="))
        return self._storages[key]


def load_state_dict(path) -> dict[str, np.ndarray]:
    """Read a torch zip checkpoint -> {key: np.ndarray}; strips a leading `module.` prefix.

    Accepts a bare state_dict or a dict with a 'state_dict'/'model' entry holding one.
    Raises CheckpointError (with the file name) for anything unreadable or unsafe.
    """
    path = str(path)
    if not Path(path).is_file():
        raise CheckpointError(f"{path}: weights file not found")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"{path}: not a PyTorch zip checkpoint (legacy/non-zip formats are not supported; "
            "re-save it with torch.save(..., _use_new_zipfile_serialization=True))")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            pkl = [n for n in names if n.endswith("data.pkl") and n.count("/") == 1]
            if not pkl:
                raise CheckpointError(f"{path}: zip has no '<name>/data.pkl' (not a torch file)")
            prefix = pkl[0][: -len("data.pkl")]
            byteorder = "little"
            if f"{prefix}byteorder" in names:
                byteorder = zf.read(f"{prefix}byteorder").decode().strip()
                if byteorder not in ("little", "big"):
                    raise CheckpointError(f"{path}: bad byteorder {byteorder!r}")
            up = _RestrictedUnpickler(zf.read(pkl[0]), zf, prefix, path, byteorder)
            obj = up.load()
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, OSError, zlib.error,
            TypeError, ValueError, AttributeError, IndexError, KeyError) as e:
        raise CheckpointError(f"{path}: corrupt or truncated checkpoint ({e})") from e
    if isinstance(obj, dict) and not any(isinstance(v, np.ndarray) for v in obj.values()):
        for k in ("state_dict", "model"):
            if isinstance(obj.get(k), dict):
                obj = obj[k]
                break
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: top-level object is {type(obj).__name__}, not a dict")
    out = {}
    for k, v in obj.items():
        if not isinstance(v, np.ndarray):
            raise CheckpointError(f"{path}: entry '{k}' is {type(v).__name__}, not a tensor")
        key = k[len("module."):] if k.startswith("module.") else k
        out[key] = v
    return out
