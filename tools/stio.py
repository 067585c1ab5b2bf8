"""Deterministic safetensors writer.

``safetensors.torch.save_file`` (0.8) serialises ``__metadata__`` from a Rust HashMap, so the
header's key order -- and therefore the file's bytes -- change from run to run. This writer
produces byte-identical files for identical inputs:

* header JSON with sorted keys, no whitespace, padded with spaces so that the data starts at a
  multiple of 8 bytes;
* tensors laid out by (itemsize descending, name), so that every tensor's data is aligned to its
  element size (f32/i32 at 4, f16 at 2) given the 8-byte aligned data start;
* little-endian, C-contiguous.

Files are readable by the ``safetensors`` Python package and the Rust crate.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

_DTYPES = {
    np.dtype("float64"): "F64",
    np.dtype("float32"): "F32",
    np.dtype("float16"): "F16",
    np.dtype("int64"): "I64",
    np.dtype("int32"): "I32",
    np.dtype("int16"): "I16",
    np.dtype("int8"): "I8",
    np.dtype("uint8"): "U8",
    np.dtype("bool"): "BOOL",
}


def _to_numpy(x) -> np.ndarray:
    try:
        import torch

        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().contiguous().numpy()
    except ImportError:  # pragma: no cover
        pass
    x = np.asarray(x)
    if x.dtype.byteorder == ">":
        x = x.astype(x.dtype.newbyteorder("<"))
    return np.ascontiguousarray(x)


def save(tensors: dict, path, metadata: dict | None = None) -> None:
    arrays = {k: _to_numpy(v) for k, v in tensors.items()}
    for k, a in arrays.items():
        if a.dtype not in _DTYPES:
            raise TypeError(f"{k}: unsupported dtype {a.dtype}")
    order = sorted(arrays, key=lambda k: (-arrays[k].dtype.itemsize, k))
    header = {}
    offset = 0
    for k in order:
        a = arrays[k]
        n = a.nbytes
        header[k] = {
            "dtype": _DTYPES[a.dtype],
            "shape": [int(s) for s in a.shape],
            "data_offsets": [offset, offset + n],
        }
        offset += n
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    blob = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()
    pad = (-(8 + len(blob))) % 8
    blob += b" " * pad
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(len(blob).to_bytes(8, "little"))
        f.write(blob)
        for k in order:
            f.write(arrays[k].tobytes(order="C"))
    tmp.replace(path)
    path.chmod(0o644)
