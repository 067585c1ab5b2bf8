"""The official dicts, key by key (shapes and dtypes as the official code returns them on
the CPU), the torch-style methods, the helpers, and the calls beyond the official API."""

import numpy as np
import pytest

import lightglue_wgpu
from lightglue_wgpu import LightGlue, rbd
from conftest import features


def test_result_keys_shapes_and_dtypes(disk_matcher, tiny):
    m, n = len(tiny["kpts0"]), len(tiny["kpts1"])
    r = disk_matcher({"image0": features(tiny, 0), "image1": features(tiny, 1)})
    assert set(r) == {"matches0", "matches1", "matching_scores0", "matching_scores1",
                      "matches", "scores", "stop", "prune0", "prune1"}
    expect = {
        "matches0": ((1, m), np.int64), "matches1": ((1, n), np.int64),
        "matching_scores0": ((1, m), np.float32), "matching_scores1": ((1, n), np.float32),
        "prune0": ((1, m), np.int64), "prune1": ((1, n), np.int64),
    }
    for key, (shape, dtype) in expect.items():
        assert r[key].shape == shape and r[key].dtype == dtype, key
    assert isinstance(r["matches"], list) and isinstance(r["scores"], list)
    s = int((r["matches0"] >= 0).sum())
    assert r["matches"][0].shape == (s, 2) and r["matches"][0].dtype == np.int64
    assert r["scores"][0].shape == (s,) and r["scores"][0].dtype == np.float32
    assert type(r["stop"]) is int
    u = rbd(r)
    assert u["matches0"].shape == (m,) and u["matches"].shape == (s, 2) and u["stop"] == r["stop"]


def test_torch_style_calls_return_the_model(disk_matcher):
    assert disk_matcher.eval() is disk_matcher
    assert disk_matcher.to("cuda") is disk_matcher and disk_matcher.cuda() is disk_matcher
    assert disk_matcher.kernels in ("tiled", "per_point")


def test_inputs_of_other_types_and_dtypes_are_taken(disk_matcher, tiny):
    want = disk_matcher({"image0": features(tiny, 0), "image1": features(tiny, 1)})
    as_lists = {
        f"image{i}": {
            "keypoints": tiny[f"kpts{i}"][None].astype(np.float64).tolist(),
            "descriptors": tiny[f"desc{i}"][None].astype(np.float64),
            "image_size": tuple(float(v) for v in tiny[f"size{i}"]),
        }
        for i in (0, 1)
    }
    got = disk_matcher(as_lists)
    np.testing.assert_array_equal(got["matches0"], want["matches0"])


def test_a_batch_is_pairs_each_with_its_own_result(disk_matcher, tiny):
    f0, f1 = features(tiny, 0), features(tiny, 1)
    one = disk_matcher({"image0": f0, "image1": f1})
    swapped = disk_matcher({"image0": f1, "image1": f0})
    both = disk_matcher({
        "image0": {k: np.concatenate([f0[k], f1[k]]) for k in f0},
        "image1": {k: np.concatenate([f1[k], f0[k]]) for k in f0},
    })
    assert both["matches0"].shape == (2, len(tiny["kpts0"]))
    np.testing.assert_array_equal(both["matches0"][0], one["matches0"][0])
    np.testing.assert_array_equal(both["matches0"][1], swapped["matches0"][0])
    assert both["stop"].dtype == np.int64
    assert list(both["stop"]) == [one["stop"], swapped["stop"]]
    assert len(both["matches"]) == 2


def test_match_batch_and_one_to_many_give_each_pair_its_own_result(disk_matcher, tiny):
    f0, f1 = features(tiny, 0), features(tiny, 1)
    alone = disk_matcher({"image0": f0, "image1": f1})
    batch = disk_matcher.match_batch([(f0, f1), (rbd(f0), rbd(f1)), (f1, f0)])
    assert len(batch) == 3
    for r in batch[:2]:
        for key in ("matches0", "matches1", "prune0", "prune1"):
            np.testing.assert_array_equal(r[key], alone[key])
        assert r["stop"] == alone["stop"]
    many = disk_matcher.match_one_to_many(f0, [f1, f1])
    for r in many:
        np.testing.assert_array_equal(r["matches0"], alone["matches0"])
        np.testing.assert_allclose(r["matching_scores0"], alone["matching_scores0"], atol=1e-5)


def test_no_keypoints_is_the_official_empty_result(disk_matcher, tiny):
    f0 = features(tiny, 0)
    empty = {"keypoints": np.zeros((1, 0, 2), np.float32),
             "descriptors": np.zeros((1, 0, 128), np.float32),
             "image_size": f0["image_size"]}
    r = disk_matcher({"image0": f0, "image1": empty})
    assert (r["matches0"] == -1).all() and r["matches1"].shape == (1, 0)
    assert r["matches"].shape == (1, 0, 2) and r["scores"].shape == (1, 0)
    assert r["stop"] == 1 and (r["prune0"] == 1).all()


def test_image_size_left_out_falls_back_to_the_keypoint_extent(disk_matcher, tiny):
    f0, f1 = features(tiny, 0), features(tiny, 1)
    k = tiny["kpts0"]
    extent = (1 + k.max(0) - k.min(0))[None]
    by_extent = disk_matcher({"image0": {**f0, "image_size": extent}, "image1": f1})
    f0 = {key: v for key, v in f0.items() if key != "image_size"}
    left_out = disk_matcher({"image0": f0, "image1": f1})
    np.testing.assert_array_equal(left_out["matches0"], by_extent["matches0"])


def test_device_names_the_adapter_and_kernels():
    d = lightglue_wgpu.device()
    assert {"name", "backend", "device_type", "driver", "kernels"} <= set(d)
    assert d["kernels"] in ("tiled", "per_point")


def test_weights_dir_takes_a_folder(tmp_path):
    import os
    import pathlib
    import shutil

    name = "disk_lightglue.safetensors"
    cache = [os.environ.get("LIGHTGLUE_WEIGHTS_DIR"), os.environ.get("XDG_CACHE_HOME"),
             str(pathlib.Path.home() / ".cache")]
    src = next(p for p in (pathlib.Path(d) / sub / name for d in cache if d
                           for sub in ("", "lightglue-wgpu")) if p.is_file())
    shutil.copy(src, tmp_path / name)
    m = LightGlue(features="disk", weights_dir=tmp_path)
    assert m.conf.input_dim == 128


def test_unknown_options_are_refused():
    with pytest.raises(TypeError, match="depth_confidance"):
        LightGlue(features="disk", depth_confidance=0.9)
    with pytest.raises(ValueError, match="orb"):
        LightGlue(features="orb")


def test_every_released_lightglue_is_named(tmp_path):
    # superpoint, sift and doghardnet are released on GitHub only: with an empty weights
    # folder the file they need is named (nothing is downloaded).
    for features in ("superpoint", "sift", "doghardnet"):
        with pytest.raises(lightglue_wgpu.WeightsError, match=f"{features}_lightglue"):
            LightGlue(features=features, weights_dir=tmp_path)
