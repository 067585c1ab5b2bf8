"""DISK and ALIKED through ``.extract`` give the official keypoints, with the Rust
extractor tests' tolerances (tests/disk.rs, tests/aliked.rs): on the committed crops
(OpenCV's decode stored as PNG), at their size."""

import numpy as np
import pytest

import lightglue_wgpu
from lightglue_wgpu import ALIKED, load_image
from conftest import read_fixture


def fixture_image(f, tmp_path, key="image_png"):
    path = tmp_path / "image.png"
    path.write_bytes(f[key].tobytes())
    return load_image(path)


def test_disk_gives_the_official_keypoints(disk_extractor, tmp_path):
    f = read_fixture("disk_extract_small")
    feats = disk_extractor.extract(fixture_image(f, tmp_path), resize=None)
    k, s, d = feats["keypoints"][0], feats["keypoint_scores"][0], feats["descriptors"][0]
    want = f["keypoints"]
    assert len(k) == len(want) == 320
    ours = {tuple(p) for p in k.astype(int)}
    theirs = {tuple(p) for p in want.astype(int)}
    agreement = len(ours & theirs) / max(len(ours), len(theirs))
    assert agreement >= 0.99, agreement
    index = {tuple(p): i for i, p in enumerate(want.astype(int))}
    pairs = [(i, index[tuple(p)]) for i, p in enumerate(k.astype(int)) if tuple(p) in index]
    a, b = zip(*pairs)
    assert np.abs(s[list(a)] - f["scores"][list(b)]).max() < 2e-3
    assert np.abs(d[list(a)] - f["descriptors"][list(b)]).max() < 2e-4


def test_aliked_gives_the_official_keypoints(tmp_path):
    f = read_fixture("aliked_extract_small")
    feats = ALIKED(model_name="aliked-n16").extract(fixture_image(f, tmp_path), resize=None)
    k, s, d = feats["keypoints"][0], feats["keypoint_scores"][0], feats["descriptors"][0]
    want, ws, wd = f["n16.keypoints"], f["n16.scores"], f["n16.descriptors"].astype(np.float32)
    assert len(k) == len(want)
    dist = np.linalg.norm(want[:, None, :] - k[None, :, :], axis=-1)
    nearest = dist.argmin(1)
    assert (dist.min(1) <= 0.5).all(), dist.min(1).max()
    assert np.abs(s[nearest] - ws).max() < 1e-3
    cos = (d[nearest] * wd).sum(-1)
    assert cos.min() >= 0.999, cos.min()


def test_feature_dict_keys_shapes_and_dtypes(disk_extractor, tmp_path):
    f = read_fixture("disk_extract_small")
    image = fixture_image(f, tmp_path)
    h, w = image.shape[1:]
    feats = disk_extractor.extract(image, resize=128)
    assert set(feats) == {"keypoints", "keypoint_scores", "descriptors", "image_size"}
    k = feats["keypoints"]
    assert k.ndim == 3 and k.shape[0] == 1 and k.shape[2] == 2 and k.dtype == np.float32
    assert feats["keypoint_scores"].shape == k.shape[:2] and feats["keypoint_scores"].dtype == np.float32
    assert feats["descriptors"].shape == k.shape[:2] + (128,) and feats["descriptors"].dtype == np.float32
    np.testing.assert_array_equal(feats["image_size"], np.array([[w, h]], np.float32))
    # Keypoints in the original image's pixels: (k + 0.5) / scale - 0.5 of the resized ones.
    assert k[..., 0].max() > 128 and k[..., 0].max() <= w - 0.5 and k[..., 1].max() <= h - 0.5
    np.testing.assert_allclose(np.linalg.norm(feats["descriptors"][0], axis=-1), 1, atol=1e-5)


def test_match_pair_runs_extractor_and_matcher(disk_extractor, disk_matcher, tmp_path):
    f = read_fixture("disk_extract_small")
    image = fixture_image(f, tmp_path)
    feats0, feats1, m = lightglue_wgpu.match_pair(disk_extractor, disk_matcher, image, image, resize=128)
    assert feats0["keypoints"].ndim == 2 and m["matches0"].ndim == 1
    n = len(feats0["keypoints"])
    # An image with itself: most points match themselves.
    assert (m["matches0"] == np.arange(n)).mean() > 0.9


def test_aliked_t16_is_refused_by_the_matcher_with_the_crates_message(tmp_path):
    f = read_fixture("aliked_extract_small")
    feats = ALIKED(model_name="aliked-t16").extract(fixture_image(f, tmp_path), resize=None)
    assert feats["descriptors"].shape[-1] == 64
    matcher = lightglue_wgpu.LightGlue(features="aliked")
    with pytest.raises(ValueError, match="× 128 descriptor values"):
        matcher({"image0": feats, "image1": feats})
