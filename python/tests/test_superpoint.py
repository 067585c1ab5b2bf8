"""``SuperPoint``: the official extractor's interface on the crate's SuperPoint, against the
official ``superpoint.py`` with seeded weights of the released shapes (Magic Leap's
``superpoint_v1.pth`` is on GitHub, which CI does not reach): the fixture
``superpoint_extract_small`` (tools/reference_superpoint.py) stores the weights' recipe, and
tools/seeded.py rebuilds them."""

import importlib.util
import json

import numpy as np
import pytest

from conftest import ROOT, read_fixture
from lightglue_wgpu import LightGlue, SuperPoint, WeightsError, load_image


def _seeded():
    spec = importlib.util.spec_from_file_location("seeded", ROOT / "tools" / "seeded.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def _write_safetensors(path, tensors):
    header, blobs, off = {}, [], 0
    for name, a in tensors.items():
        b = np.ascontiguousarray(a, "<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    path.write_bytes(len(h).to_bytes(8, "little") + h + b"".join(blobs))


@pytest.fixture(scope="module")
def small():
    return read_fixture("superpoint_extract_small")


@pytest.fixture(scope="module")
def seeded_dir(small, tmp_path_factory):
    r = json.loads(small.meta["seeded_weights"])
    d = tmp_path_factory.mktemp("superpoint_weights")
    sd = _seeded().state_dict([tuple(t) for t in r["tensors"]], r["seed"])
    _write_safetensors(d / "superpoint.safetensors", sd)
    return d


def test_superpoint_gives_the_official_keypoints(small, seeded_dir, tmp_path):
    png = read_fixture("aliked_extract_small")["image_png"]
    (tmp_path / "crop.png").write_bytes(png.tobytes())
    image = load_image(tmp_path / "crop.png")
    sp = SuperPoint(max_num_keypoints=256, weights_dir=seeded_dir).eval()
    f = sp.extract(image, resize=None)
    k = f["keypoints"][0]
    assert k.shape == small["top.keypoints"].shape
    np.testing.assert_array_equal(k, small["top.keypoints"])
    np.testing.assert_allclose(f["keypoint_scores"][0], small["top.scores"], rtol=1e-4, atol=1e-7)
    d = f["descriptors"][0][::4]
    want = small["top.descriptors"].astype(np.float32)
    cos = (d * want).sum(1) / np.linalg.norm(d, axis=1) / np.linalg.norm(want, axis=1)
    assert cos.min() > 0.9999, cos.min()
    assert f["descriptors"].shape == (1, 256, 256)


def test_superpoint_options_and_weights():
    with pytest.raises(ValueError, match="max_num_keypoints"):
        SuperPoint(max_num_keypoints=0)
    with pytest.raises(ValueError, match="descriptor_dim"):
        SuperPoint(descriptor_dim=128)


def test_missing_superpoint_weights_are_named(tmp_path):
    with pytest.raises(WeightsError, match="superpoint.safetensors"):
        SuperPoint(weights_dir=tmp_path)
    # The official default matcher is superpoint's.
    assert LightGlue.__init__.__defaults__ == ("superpoint",)
