"""Shared fixtures: the committed reference files (tests/fixtures, written by
tools/reference.py from the authors' PyTorch code) read with numpy alone, and one matcher of
each configuration for the whole session (building one compiles its kernels)."""

import json
import pathlib
from typing import Any, Dict

import numpy as np
import pytest

import lightglue_wgpu

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures"

_DTYPES = {"F32": "<f4", "F16": "<f2", "I32": "<i4", "I64": "<i8", "U8": "u1"}


class Fixture(dict):
    """A safetensors file's tensors by name, and its metadata as ``.meta``."""

    meta: Dict[str, str]


def read_fixture(name: str) -> Fixture:
    """``tests/fixtures/<name>.safetensors``."""
    b = (FIXTURES / f"{name}.safetensors").read_bytes()
    n = int.from_bytes(b[:8], "little")
    header = json.loads(b[8 : 8 + n])
    out = Fixture()
    out.meta = header.pop("__metadata__", {})
    for key, t in header.items():
        lo, hi = t["data_offsets"]
        out[key] = np.frombuffer(b[8 + n + lo : 8 + n + hi], _DTYPES[t["dtype"]]).reshape(t["shape"])
    return out


def features(f: Fixture, i: int) -> Dict[str, Any]:
    """Image ``i``'s features of a matcher fixture, batched as ``extract`` returns them."""
    return {
        "keypoints": f[f"kpts{i}"][None],
        "descriptors": f[f"desc{i}"][None],
        "image_size": f[f"size{i}"][None],
    }


@pytest.fixture(scope="session", autouse=True)
def report_device():
    """Names the adapter once (the tests fail, never skip, without one)."""
    print("\nlightglue_wgpu.device():", lightglue_wgpu.device())


@pytest.fixture(scope="session")
def disk_matcher():
    """The released DISK LightGlue with the official settings."""
    return lightglue_wgpu.LightGlue(features="disk").eval()


@pytest.fixture(scope="session")
def full_matcher():
    """The same without early exit or pruning (the fixtures' "full" runs)."""
    return lightglue_wgpu.LightGlue(features="disk", depth_confidence=-1, width_confidence=-1)


@pytest.fixture(scope="session")
def tiny():
    """The 32-point synthetic pair."""
    return read_fixture("disk_synth_tiny_32")


@pytest.fixture(scope="session")
def disk_extractor():
    """The released DISK with the official settings."""
    return lightglue_wgpu.DISK(max_num_keypoints=512).eval()
