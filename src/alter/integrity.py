"""Content checksums: what every file the project writes carries, and every reader checks.

One sha256 per thing that can be damaged on disk, over a canonical form of its content (not over the
file's bytes), so the same content always has the same digest and a reader can recompute it from what
it has read:

- `array_sha256`: an array's dtype, shape and C-order bytes (each HDF5 dataset, docs/data-format.md);
- `json_sha256`: canonical JSON (sorted keys, no spaces) of a JSON-able value (results files, HDF5
  attributes);
- `tensors_sha256`: the named tensors of a checkpoint and its JSON config (safetensors);
- `nested_sha256`: a nested state of dicts, lists, tensors and scalars (the resume state).

This module imports numpy only; torch is imported by the functions that take tensors.
"""

import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np


def canonical_json(value: Any) -> bytes:
    """The canonical JSON of `value`: sorted keys, no spaces, UTF-8 (NaN and infinities as Python writes them)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


def json_sha256(value: Any) -> str:
    return hashlib.sha256(canonical_json(value)).hexdigest()


def _update_array(digest: "hashlib._Hash", array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    digest.update(f"{array.dtype.str}{list(array.shape)}".encode())
    digest.update(memoryview(array.reshape(-1).view(np.uint8)))


def array_sha256(array: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and bytes: a change of any element, type or shape changes it."""
    digest = hashlib.sha256()
    _update_array(digest, np.asarray(array))
    return digest.hexdigest()


def _update_tensor(digest: "hashlib._Hash", tensor: Any) -> None:
    import torch

    flat = tensor.detach().cpu().contiguous().reshape(-1)
    digest.update(f"{tensor.dtype}{list(tensor.shape)}".encode())
    digest.update(memoryview(flat.view(torch.uint8).numpy()))


def tensors_sha256(tensors: Mapping[str, Any], config: str = "") -> str:
    """sha256 of named tensors (in name order: dtype, shape, bytes) and of a config string."""
    digest = hashlib.sha256(config.encode())
    for name in sorted(tensors):
        digest.update(name.encode() + b"\0")
        _update_tensor(digest, tensors[name])
    return digest.hexdigest()


def nested_sha256(value: Any) -> str:
    """sha256 of a nested value of dicts, lists/tuples, tensors, arrays and scalars (type-tagged)."""
    import torch

    digest = hashlib.sha256()

    def walk(item: Any) -> None:
        if isinstance(item, Mapping):
            digest.update(b"{")
            for key in sorted(item, key=repr):
                digest.update(repr(key).encode() + b":")
                walk(item[key])
            digest.update(b"}")
        elif isinstance(item, (list, tuple)):
            digest.update(b"[")
            for element in item:
                walk(element)
                digest.update(b",")
            digest.update(b"]")
        elif isinstance(item, torch.Tensor):
            digest.update(b"T")
            _update_tensor(digest, item)
        elif isinstance(item, np.ndarray):
            digest.update(b"A")
            _update_array(digest, item)
        elif item is None or isinstance(item, (bool, int, float, str, bytes)):
            digest.update(f"{type(item).__name__}:{item!r};".encode())
        else:
            raise TypeError(f"nested_sha256: cannot digest a {type(item).__name__}")

    walk(value)
    return digest.hexdigest()
