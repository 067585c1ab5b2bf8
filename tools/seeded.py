"""Seeded weights that the Rust tests rebuild bit for bit (tests/common/seeded.rs).

The released SuperPoint, SIFT and DoG-HardNet LightGlue weights are on GitHub, which these
machines do not reach, so their fixtures use weights of the released shapes drawn from this
generator: a fixture stores only the recipe (per tensor: name, shape, scale, offset) in its
metadata, never the tensors (SuperPoint's take 5 MB, a LightGlue's 47 MB).

Element i of tensor `name` with seed s:
    h  = fnv1a64(name) ^ (s * 0x9E3779B97F4A7C15)
    z  = splitmix64 finaliser of h + (i + 1) * 0x9E3779B97F4A7C15   (all mod 2^64)
    u  = (z >> 40) / 2^24                                          (24 bits, in [0, 1))
    w  = float32(float64(2u - 1) * scale + offset)                 (rounded once, from f64)
"""
from __future__ import annotations

import json

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)


def fnv1a64(s: str) -> int:
    h = 0xCBF29CE484222325
    for b in s.encode():
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def uniform(name: str, n: int, seed: int = 0) -> np.ndarray:
    """n draws in [0, 1) (float64, 24-bit)."""
    with np.errstate(over="ignore"):
        h = np.uint64(fnv1a64(name) ^ ((seed * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF))
        i = np.arange(1, n + 1, dtype=np.uint64)
        z = h + i * GOLDEN
        z = (z ^ (z >> np.uint64(30))) * M1
        z = (z ^ (z >> np.uint64(27))) * M2
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(40)).astype(np.float64) / float(1 << 24)


def tensor(name: str, shape, scale: float, offset: float = 0.0, seed: int = 0) -> np.ndarray:
    """The seeded tensor: uniform in [offset - scale, offset + scale)."""
    n = int(np.prod(shape)) if len(shape) else 1
    u = uniform(name, n, seed)
    return ((2.0 * u - 1.0) * scale + offset).astype(np.float32).reshape(shape)


def state_dict(recipe: list, seed: int = 0) -> dict:
    """{name: np.ndarray} from [(name, shape, scale, offset), ...]."""
    return {n: tensor(n, s, sc, off, seed) for n, s, sc, off in recipe}


def recipe_json(recipe: list, seed: int = 0) -> str:
    """The fixture metadata entry ("seeded_weights") that tests/common/seeded.rs reads."""
    return json.dumps({"seed": seed, "tensors": [[n, list(s), float(sc), float(off)] for n, s, sc, off in recipe]})


if __name__ == "__main__":
    # The test vector tests/common/seeded.rs checks.
    print(tensor("posenc.Wr.weight", [4], 1.0, 0.0, 7).tolist())
