"""Bad input raises ValueError or TypeError with the crate's message; a missing GPU or
missing weights a RuntimeError subclass that names the fix."""

import os
import subprocess
import sys

import numpy as np
import pytest

import lightglue_wgpu
from lightglue_wgpu import GpuError, LightGlue, WeightsError, load_image
from conftest import features


def pair(tiny, **changes):
    f0, f1 = features(tiny, 0), features(tiny, 1)
    f0 = {**f0, **changes}
    return {"image0": f0, "image1": f1}


def test_wrong_shapes(disk_matcher, tiny):
    with pytest.raises(ValueError, match=r"image0 keypoints must be \[B, M, 2\], got \[32, 2\]"):
        disk_matcher(pair(tiny, keypoints=tiny["kpts0"]))
    with pytest.raises(ValueError, match="image0 descriptors must be"):
        disk_matcher(pair(tiny, descriptors=tiny["desc0"][None, :10]))
    with pytest.raises(ValueError, match="no 'image1'"):
        disk_matcher({"image0": features(tiny, 0)})


def test_wrong_dtypes(disk_matcher, tiny):
    with pytest.raises(TypeError, match="not a real number type"):
        disk_matcher(pair(tiny, keypoints=tiny["kpts0"][None].astype(np.complex64)))
    with pytest.raises(TypeError, match="not a real number type"):
        disk_matcher(pair(tiny, descriptors=np.full((1, 32, 128), "x")))


def test_nan_is_refused_with_the_crates_message(disk_matcher, tiny):
    d = tiny["desc0"][None].copy()
    d[0, 3, 7] = np.nan
    with pytest.raises(ValueError, match=r"image0: descriptors\[3\]\[7\] = NaN is not finite"):
        disk_matcher(pair(tiny, descriptors=d))
    k = tiny["kpts0"][None].copy()
    k[0, 5, 1] = np.inf
    with pytest.raises(ValueError, match=r"keypoints\[5\]"):
        disk_matcher(pair(tiny, keypoints=k))


def test_a_descriptor_width_the_weights_do_not_take(disk_matcher, tiny):
    with pytest.raises(ValueError, match=r"32 keypoints need 32 × 128 descriptor values, got 2048 values \(32 × 64\)"):
        disk_matcher(pair(tiny, descriptors=tiny["desc0"][None, :, :64]))


def test_a_bad_pair_of_a_batch_is_named(disk_matcher, tiny):
    f0, f1 = features(tiny, 0), features(tiny, 1)
    bad = {**f0, "image_size": np.array([[0.0, 10.0]], np.float32)}
    with pytest.raises(ValueError, match="pair 1: invalid input: image0: image size must be positive"):
        disk_matcher.match_batch([(f0, f1), (bad, f1)])


def test_unreadable_and_missing_images(tmp_path):
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"\xff\xd8\xff\xe0 this is no JPEG")
    with pytest.raises(ValueError, match="junk.jpg"):
        load_image(junk)
    text = tmp_path / "notes.png"
    text.write_text("hello")
    with pytest.raises(ValueError, match="not a JPEG or PNG"):
        load_image(text)
    with pytest.raises(FileNotFoundError):
        load_image(tmp_path / "absent.jpg")


def test_bad_images_for_the_extractor(disk_extractor):
    with pytest.raises(ValueError, match=r"values must be in \[0, 1\]"):
        disk_extractor.extract(np.full((3, 32, 32), 2.0, np.float32))
    with pytest.raises(ValueError, match=r"must be \[3, H, W\]"):
        disk_extractor.extract(np.zeros((32, 32), np.float32))
    with pytest.raises(ValueError, match="needs at least 16"):
        disk_extractor.extract(np.zeros((3, 8, 8), np.float32), resize=None)


def test_missing_weights_name_the_fix(tmp_path):
    with pytest.raises(WeightsError, match="weights_dir .*: no disk_lightglue.safetensors there") as e:
        LightGlue(features="disk", weights_dir=tmp_path)
    assert isinstance(e.value, RuntimeError)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    with pytest.raises(WeightsError, match="missing tensor"):
        LightGlue(weights=bad)


def test_no_gpu_is_a_gpu_error_naming_the_driver():
    # A process whose Vulkan loader finds no driver.
    env = {**os.environ, "VK_ICD_FILENAMES": "/nonexistent.json", "VK_DRIVER_FILES": "/nonexistent.json",
           "WGPU_BACKEND": "vulkan"}
    code = ("import lightglue_wgpu as l\n"
            "try:\n    l.device()\nexcept l.GpuError as e:\n"
            "    assert isinstance(e, RuntimeError); print('GpuError:', e)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "GpuError:" in out.stdout and "mesa-vulkan-drivers" in out.stdout, out.stdout


def test_gpu_error_is_exported():
    assert issubclass(GpuError, RuntimeError) and issubclass(WeightsError, RuntimeError)
    assert lightglue_wgpu.GpuError is GpuError
