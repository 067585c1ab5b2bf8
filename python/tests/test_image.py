"""``load_image`` as the official loader gives it: float32 ``[3, H, W]`` in [0, 1], RGB
order, upright by the EXIF orientation, resized by the official rule."""

import pathlib

import numpy as np

from lightglue_wgpu import load_image, resize_image
from conftest import ROOT, read_fixture


def test_the_bundled_image_as_the_official_loader_reads_it(tmp_path):
    ours = load_image(ROOT / "assets" / "DSC_0411.JPG")
    # The official loader's pixels (OpenCV's decode), stored losslessly in the fixture.
    png = tmp_path / "official.png"
    png.write_bytes(read_fixture("aliked_dsc_n16")["image1_png"].tobytes())
    official = load_image(png)
    assert ours.dtype == np.float32 and ours.shape == official.shape
    assert ours.shape[0] == 3 and 0.0 <= ours.min() and ours.max() <= 1.0
    diff = np.abs(ours - official) * 255
    # JPEG decoders differ by a few levels (tests/aliked.rs: up to 4 in a quarter of the
    # pixels); a swapped channel order or a turned image differs by tens.
    assert diff.mean() < 1.0 and np.percentile(diff, 99) <= 6, (diff.mean(), diff.max())
    assert np.abs(ours[::-1] - official).mean() * 255 > 5  # BGR would be far off
    np.testing.assert_allclose(official * 255, np.rint(official * 255), atol=1e-4)


def with_orientation(jpeg: bytes, orientation: int) -> bytes:
    """The JPEG with an EXIF block whose only tag is the orientation (little-endian TIFF)."""
    tiff = (b"II*\x00\x08\x00\x00\x00" + b"\x01\x00"
            + b"\x12\x01\x03\x00\x01\x00\x00\x00" + bytes([orientation, 0, 0, 0])
            + b"\x00\x00\x00\x00")
    app1 = b"Exif\x00\x00" + tiff
    segment = b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1
    assert jpeg[:2] == b"\xff\xd8"
    at = 2
    if jpeg[2:4] == b"\xff\xe0":  # after JFIF's APP0, which comes first
        at = 4 + int.from_bytes(jpeg[4:6], "big")
    return jpeg[:at] + segment + jpeg[at:]


def test_exif_orientation_is_applied(tmp_path):
    src = (ROOT / "assets" / "sacre_coeur1.jpg").read_bytes()
    plain = load_image(ROOT / "assets" / "sacre_coeur1.jpg")
    turned = tmp_path / "turned.jpg"
    turned.write_bytes(with_orientation(src, 6))  # 6: rotate 90° clockwise to view
    upright = load_image(turned)
    assert upright.shape == (3, plain.shape[2], plain.shape[1])
    np.testing.assert_array_equal(upright, np.rot90(plain, k=-1, axes=(1, 2)))


def test_resize_is_opencvs_area_resize():
    # OpenCV's own output (tests/data/make_cv2_area.py): shrinking is each pixel's area
    # mean, enlarging OpenCV's variant of linear interpolation; OpenCV rounds in fixed point,
    # so levels may differ by one.
    ref = np.load(pathlib.Path(__file__).with_name("data") / "cv2_area.npz")
    image = ref["image"]
    for i, size in enumerate([27, 20, 33, 80, 110, [21, 47]]):
        ours, scale = resize_image(image, size)
        want = ref[f"resized{i}"]
        assert ours.shape == want.shape and ours.dtype == np.uint8, (size, ours.shape)
        assert scale == (want.shape[1] / 55, want.shape[0] / 40)
        diff = np.abs(ours.astype(int) - want)
        assert diff.max() <= 1 and (diff > 0).mean() < 0.1, (size, diff.max(), (diff > 0).mean())


def test_load_image_resizes_the_long_side():
    loaded = load_image(ROOT / "assets" / "sacre_coeur1.jpg", resize=256)
    assert loaded.shape == (3, int(round(731 * 256 / 1024)), 256)
