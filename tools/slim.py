"""What the committed fixtures keep of what tools/reference.py computes.

The tests read only part of each reference run, and the tracked tree must stay small (it
travels to GPU machines and into the crate's repository), so `reference.py` passes every
fixture through `slim()` before writing it:

* synthetic pairs drop their images (the DISK tests use the disk_extract_* fixtures) and the
  layer-0 sub-unit outputs nobody reads;
* per-layer records (states, matchability, confidence, input projection, encodings) of pairs
  with more than ROWS points keep their first ROWS points per image; the tiny pair keeps all;
* the DSC_0410 photo is stored as PNG bytes (lossless) instead of raw RGB;
* the dense descriptor map of the small crop keeps every STEP-th pixel in x and y.

Run as a script, it applies the same policy to fixture files already written (no torch
needed): `python tools/slim.py tests/fixtures/*.safetensors`. Slimming is idempotent.
"""

from __future__ import annotations

import io
import json
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stio import save  # noqa: E402

ROWS = 16
STEP = 4
DESC_ROWS = 64
DENSE_STEP = 8
PER_LAYER = re.compile(r"^full\.(layer\d+\.(desc|match|conf)|input)\d$")
DROPPED = re.compile(r"^(image[01]|full\.layer0\.(self0|self_msg0|cross_msg[01]))$")


def _png(rgb: np.ndarray) -> np.ndarray:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="PNG", compress_level=9)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8).copy()


def slim(name: str, tensors: dict, meta: dict) -> tuple[dict, dict]:
    """The tensors and metadata a fixture keeps (numpy arrays in, numpy arrays out)."""
    t = {k: np.asarray(v) for k, v in tensors.items()}
    meta = dict(meta)
    if name.startswith("disk_synth"):
        for k in [k for k in t if DROPPED.match(k)]:
            del t[k]
        meta["images_stored"] = "no (not read by the tests; tools/reference.py recomputes them)"
        n = min(t["kpts0"].shape[0], t["kpts1"].shape[0])
        if meta.get("per_layer") == "true" and n > 2 * ROWS and "per_layer_rows" not in meta:
            for k in list(t):
                if PER_LAYER.match(k):
                    t[k] = t[k][:ROWS]
                elif re.match(r"^full\.enc\d$", k):
                    t[k] = t[k][:, :ROWS]
            meta["per_layer_rows"] = (
                f"first {ROWS} points of each image in full.layer*, full.input*, full.enc*"
            )
    if name == "disk_extract_dsc" and "image" in t:
        t["image_png"] = _png(t.pop("image"))
        meta["image"] = meta.get("image", "") + "; stored as PNG bytes in image_png (lossless)"
    if name.startswith("aliked_dsc"):
        # DSC_0410 as OpenCV decodes it is disk_extract_dsc's image_png already.
        t.pop("image0", None)
        if "image1" in t:
            t["image1_png"] = _png(t.pop("image1"))
            meta["image1"] = meta.get("image1", "") + "; OpenCV's decode stored as PNG bytes in image1_png (lossless)"
        if "descriptors_rows" not in meta:
            for k in ("desc0", "desc1"):
                t[k] = np.ascontiguousarray(t[k][:DESC_ROWS]).astype(np.float16)
            meta["descriptors_rows"] = (
                f"desc0/desc1 keep the first {DESC_ROWS} rows, as float16 (the tests check their cosine)"
            )
    if name == "aliked_extract_small" and "dense_step" not in meta:
        # Full-resolution and half-resolution stages every STEP-th pixel in x and y; only n16
        # keeps its score map (the detection's input).
        for k in ("n16.block1", "n16.x1"):
            t[k] = np.ascontiguousarray(t[k][:, ::DENSE_STEP, ::DENSE_STEP])
        for k in ("n16.block2", "n16.x2"):
            t[k] = np.ascontiguousarray(t[k][:, ::STEP, ::STEP])
        for k in [k for k in t if k.endswith(".descriptors")]:
            t[k] = t[k].astype(np.float16)
        for k in [k for k in t if k.endswith(".score_map") and not k.startswith("n16.")]:
            del t[k]
        for k in [k for k in t if k.endswith((".offsets", ".kpts_norm"))]:
            del t[k]
        for k in ("n16.block3", "n16.x3", "n32.block3", "n32.x3"):
            t[k] = t[k].astype(np.float16)
        meta["dense_step"] = f"{DENSE_STEP} (level 1), {STEP} (level 2)"
        meta["dense"] = (
            f"n16.block1, n16.x1: every {DENSE_STEP}th pixel in x and y of the padded domain; "
            f"n16.block2, n16.x2: every {STEP}th; blocks 3 and x3 and every descriptors as float16; "
            "score maps of n16 only; offsets and kpts_norm dropped"
        )
    if name == "disk_extract_small" and "descriptors_map_step" not in meta:
        t["descriptors_map"] = np.ascontiguousarray(t["descriptors_map"][:, ::STEP, ::STEP])
        meta["descriptors_map_step"] = str(STEP)
        meta["descriptors_map"] = (
            meta.get("descriptors_map", "") + f"; every {STEP}th pixel in x and y ([128,H/{STEP},W/{STEP}])"
        )
    return t, meta


_DT = {"F32": np.float32, "F16": np.float16, "I32": np.int32, "I64": np.int64, "U8": np.uint8,
       "F64": np.float64, "I16": np.int16, "I8": np.int8, "BOOL": np.bool_}


def load(path: Path) -> tuple[dict, dict]:
    b = path.read_bytes()
    n = int.from_bytes(b[:8], "little")
    header = json.loads(b[8:8 + n])
    meta = header.pop("__metadata__", {})
    base = 8 + n
    tensors = {}
    for k, v in header.items():
        s, e = v["data_offsets"]
        tensors[k] = np.frombuffer(b[base + s:base + e], dtype=_DT[v["dtype"]]).reshape(v["shape"]).copy()
    return tensors, meta


def main(paths):
    for p in map(Path, paths):
        before = p.stat().st_size
        t, meta = slim(p.name.removesuffix(".safetensors"), *load(p))
        save(t, p, meta)
        print(f"{p}: {before} -> {p.stat().st_size} bytes")


if __name__ == "__main__":
    main(sys.argv[1:])
