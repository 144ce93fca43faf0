"""Torch state-dict files (``torch.save``) read without torch, as NumPy arrays: the deployed controller's weights.

A ``torch.save`` file is a zip archive: ``<name>/data.pkl`` (the pickled structure, each tensor a reference to
a storage), ``<name>/data/<key>`` (each storage's raw bytes) and ``<name>/byteorder``. This reader runs the
pickle with an allow-list no wider than ``torch.load(weights_only=True)``'s for a state dict (``OrderedDict``
and the tensor rebuild; any other global is an error, so no code in a file runs) and builds every tensor as a
NumPy array of its storage's dtype, offset, shape and strides: the same bits torch reads (a float32 weight is
the same float32 here). A dtype NumPy lacks (bfloat16) or an unknown storage is refused.

The base install (no PyTorch) runs the shipped policies through this reader; training writes with
``torch.save`` and resumes with ``torch.load`` (``swingrl.artifacts.load(..., tensors="torch")``).
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

STORAGE_DTYPES = {"DoubleStorage": "f8", "FloatStorage": "f4", "HalfStorage": "f2", "LongStorage": "i8",
                  "IntStorage": "i4", "ShortStorage": "i2", "CharStorage": "i1", "ByteStorage": "u1",
                  "BoolStorage": "?"}


class StateDictError(ValueError):
    """A file that is not a readable torch state dict (or holds what a state dict may not)."""


def read(path: str | Path) -> object:
    """The object a ``torch.save`` file holds, every tensor a NumPy array (StateDictError otherwise)."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            pickles = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
            if len(pickles) != 1:
                raise StateDictError("not a torch.save archive (no single <name>/data.pkl)")
            root = pickles[0][: -len("data.pkl")]
            order = archive.read(root + "byteorder").decode() if root + "byteorder" in names else "little"
            if order not in ("little", "big"):
                raise StateDictError(f"unknown byte order {order!r:.20}")
            return _Unpickler(io.BytesIO(archive.read(pickles[0])), archive, root,
                              "<" if order == "little" else ">").load()
    except StateDictError as err:
        raise StateDictError(f"{path} is not a readable torch state dict: {err}") from None
    except (zipfile.BadZipFile, KeyError, OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError,
            AttributeError, IndexError) as err:
        raise StateDictError(f"{path} is not a readable torch state dict ({type(err).__name__})") from None


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, archive: zipfile.ZipFile, root: str, order: str):
        super().__init__(file)
        self.archive, self.root, self.order = archive, root, order
        self.storages: dict[str, np.ndarray] = {}

    def find_class(self, module: str, name: str):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        raise StateDictError(f"it holds {module:.40}.{name:.40}, which a state dict does not (refused unread)")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise StateDictError(f"an unknown storage reference {pid!r:.80}")
        _, kind, key, _location, numel = pid
        if key not in self.storages:
            dtype = np.dtype(self.order + STORAGE_DTYPES[kind.name]) if kind.name != "BoolStorage" else np.dtype("?")
            data = np.frombuffer(self.archive.read(f"{self.root}data/{key}"), dtype=dtype)
            if data.size != numel:
                raise StateDictError(f"storage {key!r:.20} holds {data.size} values, its record says {numel}")
            self.storages[key] = data
        return self.storages[key]


class _StorageType:
    def __init__(self, name: str):
        self.name = name


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_grad_hooks_metadata):
    """A tensor's values as an owned, native-endian NumPy array (torch's ``_rebuild_tensor_v2``)."""
    size, stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)
    if len(size) != len(stride) or offset < 0 or any(s < 0 for s in size + stride):
        raise StateDictError(f"a tensor of size {size} and stride {stride} at offset {offset}")
    numel = int(np.prod(size)) if size else 1
    if numel:
        last = offset + sum((n - 1) * s for n, s in zip(size, stride))
        if last >= storage.size:
            raise StateDictError(f"a tensor of size {size} reaches past its storage of {storage.size} values")
    view = np.lib.stride_tricks.as_strided(storage[offset:] if numel else storage, shape=size,
                                           strides=tuple(s * storage.itemsize for s in stride))
    return np.array(view, dtype=storage.dtype.newbyteorder("="))
