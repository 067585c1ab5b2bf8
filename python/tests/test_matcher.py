"""The committed fixtures matched through the official API give the official result:
``matches0``/``matches1``, ``stop`` and ``prune0``/``prune1`` exactly, the scores within the
Rust tests' tolerance (1e-3: f32 through nine layers in another summation order; a wrong
softmax axis or a missing scale moves them by > 0.1)."""

import numpy as np
import pytest

from conftest import features, read_fixture

SCORE_TOL = 1e-3


def check(result, f, run):
    for i in (0, 1):
        want = f[f"{run}.matches{i}"].astype(np.int64)
        np.testing.assert_array_equal(result[f"matches{i}"][0], want, err_msg=f"{run} matches{i}")
        err = np.abs(result[f"matching_scores{i}"][0] - f[f"{run}.mscores{i}"]).max()
        assert err < SCORE_TOL, f"{run} matching_scores{i}: max abs error {err}"
    m0 = result["matches0"][0]
    valid = np.flatnonzero(m0 >= 0)
    np.testing.assert_array_equal(result["matches"][0], np.stack([valid, m0[valid]], -1))
    np.testing.assert_allclose(result["scores"][0], result["matching_scores0"][0][valid])


@pytest.mark.parametrize(
    "name", ["disk_synth_tiny_32", "disk_synth_easy_256", "disk_synth_hard_256"]
)
def test_adaptive_fixtures_give_the_official_result(disk_matcher, name):
    f = read_fixture(name)
    r = disk_matcher({"image0": features(f, 0), "image1": features(f, 1)})
    check(r, f, "adaptive")
    assert r["stop"] == int(f["adaptive.stop"][0])
    assert isinstance(r["stop"], int)
    for i in (0, 1):
        np.testing.assert_array_equal(r[f"prune{i}"][0], f[f"adaptive.prune{i}"], err_msg=f"prune{i}")


def test_full_depth_gives_the_official_result(full_matcher):
    f = read_fixture("disk_synth_easy_256")
    r = full_matcher({"image0": features(f, 0), "image1": features(f, 1)})
    check(r, f, "full")
    assert r["stop"] == int(f["full.stop"][0]) == 9
    # Without pruning the official prune arrays are float32, n_layers everywhere.
    for i in (0, 1):
        assert r[f"prune{i}"].dtype == np.float32
        assert (r[f"prune{i}"] == 9).all()


def test_aliked_real_pair_gives_the_official_result():
    # The one full-size check: the difficult pair's 1024 ALIKED keypoints per image.
    import lightglue_wgpu

    f = read_fixture("aliked_sacre_1024")
    matcher = lightglue_wgpu.LightGlue(features="aliked")
    r = matcher({"image0": features(f, 0), "image1": features(f, 1)})
    check(r, f, "adaptive")
    assert r["stop"] == int(f["adaptive.stop"][0])
    for i in (0, 1):
        np.testing.assert_array_equal(r[f"prune{i}"][0], f[f"adaptive.prune{i}"])
