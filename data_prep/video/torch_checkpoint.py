"""Read PyTorch zip-format `state_dict` files without torch and without running pickled code.

A torch zip checkpoint holds `<prefix>/data.pkl` (pickle protocol 2) and raw little-endian
storages `<prefix>/data/<key>`. Tensors are pickled as
    torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[, meta])
with storages as persistent ids ('storage', torch.<Type>Storage, key, location, numel).
The unpickler here allows only those globals (plus collections.OrderedDict and
torch._utils._rebuild_parameter); anything else raises `UnsafeCheckpointError` before it can be
called. Pickle BUILD (`__setstate__`) is refused on every object except a state_dict's
`_metadata`, so a storage's dtype or an array's contents cannot be swapped.

Limits (a small file must not become a large allocation): storage records must be stored
uncompressed (torch never compresses them), so together they hold at most the file's own bytes;
each tensor must lie inside its storage's declared elements, which must fit in the record's
bytes; strides may not be zero or make a tensor's elements overlap; views of one storage
together may not hold more bytes than the storage. Tensors become NumPy arrays, built only
after all of that has been checked, from the storage bytes with size/stride/offset.
"""
from __future__ import annotations

import collections
import io
import math
import os
import pickle
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ibc_jax.errors import UserError

MAX_PICKLE_BYTES = 256 << 20  # data.pkl (L2CS's is ~30 kB; it holds no tensor data)


class CheckpointError(UserError):
    """A checkpoint file that cannot be read (not zip, truncated, malformed, over a limit)."""


class UnsafeCheckpointError(CheckpointError):
    """The pickle references a global outside the allow-list or tries to modify an object."""


_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
    "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
    "BFloat16Storage": None,  # known, refused: NumPy has no bfloat16
}


class _BuildRefused(Exception):
    """Internal: pickle BUILD on an object that must not change (reported with the file)."""


class _Sealed:
    """Objects the unpickler hands out: pickle BUILD calls `__setstate__`, which refuses."""

    __slots__ = ()

    def __setstate__(self, state):
        raise _BuildRefused(f"{self!r}")


class _StorageType(_Sealed):
    __slots__ = ("name", "dtype")

    def __init__(self, name: str):
        self.name = name
        self.dtype = None if _STORAGE_DTYPES[name] is None else np.dtype(_STORAGE_DTYPES[name])

    def __repr__(self):
        return f"torch.{self.name}"


class _Storage(_Sealed):
    """A storage record: '<prefix>data/<key>' in the zip, `numel` elements of `dtype`."""

    __slots__ = ("key", "record", "stype", "numel", "dtype")

    def __init__(self, key, record, stype, numel, dtype):
        self.key, self.record, self.stype, self.numel, self.dtype = (
            key, record, stype, numel, dtype)

    def __repr__(self):
        return f"storage record '{self.record}'"


class _TensorRef(_Sealed):
    """A tensor as pickled (not yet checked or built)."""

    __slots__ = ("storage", "offset", "size", "stride")

    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def __repr__(self):
        return f"a tensor on {self.storage!r}"


class _StateDict(collections.OrderedDict):
    """collections.OrderedDict as the unpickler builds it: BUILD may only set `_metadata`
    (torch's per-module version info, which is dropped)."""

    def __setstate__(self, state):
        if isinstance(state, dict) and set(state) <= {"_metadata"}:
            return
        raise _BuildRefused(f"an OrderedDict (state {state!r:.60})")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, zf: zipfile.ZipFile, prefix: str, path: str,
                 file_bytes: int):
        super().__init__(io.BytesIO(data))
        self._zf, self._prefix, self._path, self._file_bytes = zf, prefix, path, file_bytes
        self._storages: dict[str, _Storage] = {}

    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return _StateDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return self._rebuild_tensor_v2
        if (module, name) == ("torch._utils", "_rebuild_parameter"):
            return self._rebuild_parameter
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        raise UnsafeCheckpointError(
            f"{self._path}: checkpoint pickle references forbidden global '{module}.{name}'; "
            "only plain state_dict tensors are allowed")

    def _rebuild_tensor_v2(self, storage, storage_offset, size, stride, requires_grad=False,
                           backward_hooks=None, metadata=None):
        if not isinstance(storage, _Storage):
            raise CheckpointError(
                f"{self._path}: tensor storage is {type(storage).__name__}, not a storage")
        return _TensorRef(storage, storage_offset, size, stride)

    def _rebuild_parameter(self, data, requires_grad=False, backward_hooks=None):
        if not isinstance(data, _TensorRef):
            raise CheckpointError(
                f"{self._path}: parameter data is {type(data).__name__}, not a tensor")
        return data

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise CheckpointError(f"{self._path}: unsupported persistent id {pid!r:.80}")
        _, stype, key, _location, numel = pid
        key = str(key)
        record = f"{self._prefix}data/{key}"
        if key in self._storages:
            s = self._storages[key]
            if (s.stype, s.numel) != (stype.name, numel):
                raise CheckpointError(
                    f"{self._path}: storage record '{record}' is declared twice, as {s.numel} x "
                    f"{s.stype} and as {numel!r} x {stype.name}")
            return s
        if stype.dtype is None:
            raise CheckpointError(
                f"{self._path}: storage record '{record}' is {stype.name}, which is not "
                "supported (re-save the weights as float32)")
        if not _is_int(numel) or numel < 0:
            raise CheckpointError(
                f"{self._path}: storage record '{record}': bad element count {numel!r}")
        try:
            info = self._zf.getinfo(record)
        except KeyError:
            raise CheckpointError(f"{self._path}: storage entry '{record}' missing") from None
        if info.compress_type != zipfile.ZIP_STORED:
            raise CheckpointError(
                f"{self._path}: storage record '{record}' is compressed (zip method "
                f"{info.compress_type}); torch stores storages uncompressed, so this file was "
                "repacked or crafted: refused (re-save it with torch.save)")
        need = numel * stype.dtype.itemsize
        if info.file_size < need or info.file_size > self._file_bytes:
            raise CheckpointError(
                f"{self._path}: storage '{record}' has {info.file_size} bytes, expected "
                f"{need} ({numel} x {stype.dtype}; the file has {self._file_bytes} bytes)")
        s = _Storage(key, record, stype.name, numel, stype.dtype)
        self._storages[key] = s
        return s


def _view_bytes(path: str, key: str, t: _TensorRef) -> tuple[tuple, int]:
    """Check one tensor against its storage -> (view id, bytes it needs as an array)."""
    st = t.storage
    where = (f"{path}: tensor '{key}' (storage record '{st.record}', offset {t.offset!r}, "
             f"size {t.size!r}, stride {t.stride!r})")
    if not (isinstance(t.size, tuple) and isinstance(t.stride, tuple)
            and all(_is_int(v) for v in t.size + t.stride) and _is_int(t.offset)):
        raise CheckpointError(f"{where}: offset, size and stride must be integers")
    size, stride, offset = t.size, t.stride, t.offset
    if len(size) != len(stride) or min(size + stride + (offset,)) < 0:
        raise CheckpointError(f"{where}: bad tensor size {size} / stride {stride}")
    numel = math.prod(size)
    if numel:
        # Non-overlapping: in order of stride, each stride steps past everything before it.
        span = 0
        dims = sorted((s, n, d) for d, (n, s) in enumerate(zip(size, stride, strict=True)) if n > 1)
        for s, n, d in dims:
            if s == 0:
                raise CheckpointError(
                    f"{where}: stride 0 on dimension {d} of size {n} (a broadcast view would "
                    "repeat one element; torch never saves one)")
            if s <= span:
                raise CheckpointError(f"{where}: strides make the tensor's elements overlap")
            span += (n - 1) * s
        if offset + span >= st.numel:
            raise CheckpointError(
                f"{where}: tensor (offset {offset}, size {size}, stride {stride}) exceeds its "
                f"storage of {st.numel} elements")
    return (st.key, offset, size, stride), numel * st.dtype.itemsize


def _build_tensors(path: str, zf: zipfile.ZipFile, refs: dict, byteorder: str
                   ) -> dict[str, np.ndarray]:
    """Check every tensor and the bytes they need, then build the NumPy arrays."""
    views, used = {}, collections.Counter()
    for key, t in refs.items():
        vid, nbytes = _view_bytes(path, key, t)
        if vid not in views:  # identical views (tied weights) are built once
            views[vid] = None
            used[t.storage.key] += nbytes
            st = t.storage
            if used[st.key] > st.numel * st.dtype.itemsize:
                raise CheckpointError(
                    f"{path}: tensors up to '{key}' need {used[st.key]} bytes from storage "
                    f"record '{st.record}', which holds {st.numel * st.dtype.itemsize}: "
                    "overlapping views")
    arrays, out = {}, {}
    for key, t in refs.items():
        st = t.storage
        vid = (st.key, t.offset, t.size, t.stride)
        if views[vid] is None:
            if st.key not in arrays:
                raw = zf.read(st.record)
                le = st.dtype.newbyteorder("<" if byteorder == "little" else ">")
                arrays[st.key] = np.frombuffer(raw, le, count=st.numel).astype(st.dtype)
            a = arrays[st.key]
            if 0 in t.size:
                views[vid] = np.zeros(t.size, st.dtype)
            else:
                views[vid] = np.array(np.lib.stride_tricks.as_strided(
                    a[t.offset:], shape=t.size, strides=tuple(s * a.itemsize for s in t.stride)))
        out[key] = views[vid]
    return out


def _byteorder(zf: zipfile.ZipFile, path: str, prefix: str) -> str:
    name = f"{prefix}byteorder"
    if name not in zf.namelist():
        return "little"
    if zf.getinfo(name).file_size > 16:
        raise CheckpointError(f"{path}: '{name}' is {zf.getinfo(name).file_size} bytes")
    byteorder = zf.read(name).decode(errors="replace").strip()
    if byteorder not in ("little", "big"):
        raise CheckpointError(f"{path}: bad byteorder {byteorder!r}")
    return byteorder


def _prefix(zf: zipfile.ZipFile, path: str) -> str:
    pkl = [n for n in zf.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
    if not pkl:
        raise CheckpointError(f"{path}: zip has no '<name>/data.pkl' (not a torch file)")
    return pkl[0][: -len("data.pkl")]


def load_state_dict(path) -> dict[str, np.ndarray]:
    """Read a torch zip checkpoint -> {key: np.ndarray}; strips a leading `module.` prefix.

    Accepts a bare state_dict or a dict with a 'state_dict'/'model' entry holding one.
    Raises CheckpointError (with the file name, and the tensor or storage record) for anything
    unreadable, unsafe or over the limits in the module docstring.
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
            prefix = _prefix(zf, path)
            byteorder = _byteorder(zf, path, prefix)
            info = zf.getinfo(f"{prefix}data.pkl")
            if info.file_size > MAX_PICKLE_BYTES:
                raise CheckpointError(
                    f"{path}: '{info.filename}' declares {info.file_size} bytes, over the "
                    f"{MAX_PICKLE_BYTES}-byte limit for a state_dict pickle")
            up = _RestrictedUnpickler(zf.read(info.filename), zf, prefix, path,
                                      os.path.getsize(path))
            try:
                obj = up.load()
            except _BuildRefused as e:
                raise UnsafeCheckpointError(
                    f"{path}: checkpoint pickle tries to modify {e} (pickle BUILD / "
                    "__setstate__); only plain state_dict tensors are allowed") from None
            if isinstance(obj, dict) and not any(isinstance(v, _TensorRef) for v in obj.values()):
                for k in ("state_dict", "model"):
                    if isinstance(obj.get(k), dict):
                        obj = obj[k]
                        break
            if not isinstance(obj, dict):
                raise CheckpointError(
                    f"{path}: top-level object is {type(obj).__name__}, not a dict")
            for k, v in obj.items():
                if not isinstance(v, _TensorRef):
                    raise CheckpointError(
                        f"{path}: entry '{k}' is {type(v).__name__}, not a tensor")
            arrays = _build_tensors(path, zf, {str(k): v for k, v in obj.items()}, byteorder)
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, OSError, zlib.error,
            TypeError, ValueError, AttributeError, IndexError, KeyError) as e:
        raise CheckpointError(f"{path}: corrupt or truncated checkpoint ({e})") from e
    return {(k[len("module."):] if k.startswith("module.") else k): v for k, v in arrays.items()}
