#!/usr/bin/env python3
"""A real client of `lightglue pairs`' COLMAP database: pycolmap (PyPI `pycolmap`, 4.x).

1. Runs `lightglue pairs` on the bundled sacre_coeur pair (default settings: 2048 keypoints).
2. Builds the same database from the official matches of that pair (the fixture
   tests/fixtures/disk_sacre_2048.safetensors: official DISK keypoints and adaptive LightGlue
   matches), imported the same way: our cameras, rigs, frames and images, keypoints + 0.5.
3. Runs `pycolmap.verify_matches` on both and asserts our verified inliers are at least
   95 % of the official ones' (the note's figure: 414 of 451, UNCALIBRATED).
4. Runs `pycolmap.incremental_mapping` on ours and prints the outcome (a two-view scene may
   be refused as a bad initial pair with default options; that is reported, not failed).

Usage: python3 tests/python/check_colmap.py [--binary target/release/lightglue]
(default: builds it with `cargo build --release --features cli --bin lightglue`).
Exit status 0 when the check holds.
"""

import argparse
import os
import shutil
import sqlite3
import struct
import subprocess
import sys
import tempfile

import numpy as np
import pycolmap
from safetensors.numpy import load_file

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MAX_IMAGE_ID = 2147483647
NAMES = ("sacre_coeur1.jpg", "sacre_coeur2.jpg")


def pair_id(a, b):
    a, b = min(a, b), max(a, b)
    return a * MAX_IMAGE_ID + b


def build_binary():
    subprocess.run(
        ["cargo", "build", "--release", "--features", "cli", "--bin", "lightglue"],
        cwd=ROOT,
        check=True,
    )
    return os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "lightglue")


def verified(db_path, pairs_path):
    """(inliers, config name, matches) of the one pair after verify_matches."""
    pycolmap.verify_matches(db_path, pairs_path)
    con = sqlite3.connect(db_path)
    (m_rows,) = con.execute("SELECT rows FROM matches").fetchone()
    row = con.execute("SELECT rows, config FROM two_view_geometries").fetchone()
    con.close()
    if row is None:
        return 0, "none", m_rows
    rows, config = row
    try:
        name = pycolmap.TwoViewGeometryConfiguration(config).name
    except Exception:  # noqa: BLE001 - an unknown code is still printed
        name = str(config)
    return rows, name, m_rows


def official_database(ours, out):
    """A copy of our database with the fixture's keypoints and matches instead of ours."""
    shutil.copyfile(ours, out)
    fx = load_file(os.path.join(ROOT, "tests", "fixtures", "disk_sacre_2048.safetensors"))
    con = sqlite3.connect(out)
    ids = dict(con.execute("SELECT name, image_id FROM images"))
    sizes = {
        n: (w, h)
        for n, w, h in con.execute(
            "SELECT images.name, width, height FROM images JOIN cameras USING (camera_id)"
        )
    }
    for i, n in enumerate(NAMES):
        fs = tuple(int(v) for v in fx[f"size{i}"])
        assert sizes[n] == fs, f"{n}: our camera is {sizes[n]}, the fixture's image {fs}"
        k = (fx[f"kpts{i}"].astype(np.float32) + 0.5).astype("<f4")
        con.execute(
            "UPDATE keypoints SET rows = ?, cols = 2, data = ? WHERE image_id = ?",
            (len(k), k.tobytes(), ids[n]),
        )
    m0 = fx["adaptive.matches0"]
    idx = np.nonzero(m0 >= 0)[0]
    m = np.stack([idx, m0[idx]], axis=1).astype("<u4")
    a, b = ids[NAMES[0]], ids[NAMES[1]]
    if a > b:
        m = m[:, ::-1].copy()
    con.execute("DELETE FROM matches")
    con.execute("DELETE FROM two_view_geometries")
    con.execute(
        "INSERT INTO matches (pair_id, rows, cols, data) VALUES (?, ?, 2, ?)",
        (pair_id(a, b), len(m), m.tobytes()),
    )
    con.commit()
    con.close()
    return len(m)


def mapping(db, images, out):
    os.makedirs(out, exist_ok=True)
    try:
        recs = pycolmap.incremental_mapping(db, images, out)
    except Exception as e:  # noqa: BLE001 - reported, not failed
        return f"failed: {e}"
    if not recs:
        return "no model (COLMAP discarded every two-view model; see the log above)"
    parts = []
    for i, r in recs.items():
        parts.append(
            f"model {i}: {r.num_reg_images()} registered images, {r.num_points3D()} points, "
            f"mean reprojection error {r.compute_mean_reprojection_error():.3f} px"
        )
    return "; ".join(parts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", help="the lightglue executable (default: build it)")
    ap.add_argument("--keep", help="keep the work files in this folder")
    ap.add_argument("--min-ratio", type=float, default=0.95)
    args = ap.parse_args()
    binary = args.binary or build_binary()
    work = args.keep or tempfile.mkdtemp(prefix="lg-colmap-")
    os.makedirs(work, exist_ok=True)
    images = os.path.join(work, "images")
    os.makedirs(images, exist_ok=True)
    for n in NAMES:
        shutil.copyfile(os.path.join(ROOT, "assets", n), os.path.join(images, n))
    pairs = os.path.join(work, "pairs.txt")
    with open(pairs, "w") as f:
        f.write(f"{NAMES[0]} {NAMES[1]}\n")
    ours = os.path.join(work, "ours.db")
    official = os.path.join(work, "official.db")
    for p in (ours, official):
        if os.path.exists(p):
            os.remove(p)
    print("pycolmap", pycolmap.__version__, flush=True)
    subprocess.run(
        [binary, "pairs", "--images", images, "--pairs", pairs, "--database", ours], check=True
    )
    n_official = official_database(ours, official)
    ours_inl, ours_cfg, ours_m = verified(ours, pairs)
    off_inl, off_cfg, _ = verified(official, pairs)
    ratio = ours_inl / max(off_inl, 1)
    print(
        f"verified inliers: ours {ours_inl} of {ours_m} matches ({ours_cfg}); "
        f"official {off_inl} of {n_official} ({off_cfg}); ratio {ratio:.3f}",
        flush=True,
    )
    outcome = mapping(ours, images, os.path.join(work, "sparse"))
    print(f"incremental mapping (default options): {outcome}", flush=True)
    if ratio < args.min_ratio:
        print(f"FAIL: ours/official = {ratio:.3f} < {args.min_ratio}")
        return 1
    print("1 passed, 0 failed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
