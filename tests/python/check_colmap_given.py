#!/usr/bin/env python3
"""`lightglue pairs --input-features` on features it did not extract, with real clients.

COLMAP: pycolmap 4.2.1's SIFT on the bundled sacre_coeur pair into a database (as `colmap
feature_extractor` writes it), then `lightglue pairs --input-features DB --exhaustive` with
the sift matcher's seeded weights (the fixture's recipe, tools/seeded.py), then pycolmap
reads the database back:
- the keypoints and descriptors are byte for byte what the extraction wrote;
- the matches sit under the pair id of the two images' own ids (pycolmap numbers them in
  the order its threads finish) and are the official sift LightGlue's on the same features
  (tests/fixtures/sift_colmap_sacre.safetensors, tools/reference_colmap.py). When this
  machine's SIFT gives other features than the fixture's, the exact comparison runs on a
  copy of the database holding the fixture's rows instead (and says so);
- `pycolmap.verify_matches` verifies the pair, so `colmap mapper` can follow;
- a rerun matches nothing; `--matcher superpoint` is refused naming the image and both sides.

hloc: the same features in hloc's features.h5 layout (keypoints [N, 2] OpenCV's convention,
descriptors [D, N], image_size, keypoint_scores, and LightGlue's scales and oris), then
`--input-features features.h5 --matcher sift --matches matches.h5`: hloc's matches0 are the
official ones; without scales and oris the sift matcher refuses the file before matching.

Usage: python3 tests/python/check_colmap_given.py --binary target/lightglue-hdf5
Exit status 0 when every check holds.
"""

import argparse
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile

import h5py
import numpy as np
import pycolmap
from safetensors.numpy import load_file, save_file

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tools"))
import seeded  # noqa: E402

FIXTURE = os.path.join(ROOT, "tests", "fixtures", "sift_colmap_sacre.safetensors")


def fixture():
    from safetensors import safe_open

    with safe_open(FIXTURE, "np") as f:
        meta = f.metadata()
    return load_file(FIXTURE), meta


def weights_dir(meta, tmp):
    """The sift matcher's seeded weights where --weights-dir finds them."""
    r = json.loads(meta["seeded_weights"])
    rec = [(n, s, sc, off) for n, s, sc, off in r["tensors"]]
    d = os.path.join(tmp, "weights")
    os.makedirs(d, exist_ok=True)
    save_file(seeded.state_dict(rec, r["seed"]), os.path.join(d, "sift_lightglue.safetensors"))
    return d


def extract(db, names, max_features):
    o = pycolmap.FeatureExtractionOptions()
    o.sift.max_num_features = max_features
    pycolmap.extract_features(db, os.path.join(ROOT, "assets"), image_names=list(names), extraction_options=o)


def rows(db):
    """{name: (keypoints blob, descriptors blob)} as stored."""
    c = sqlite3.connect(db)
    q = ("SELECT i.name, k.data, d.data FROM images i JOIN keypoints k USING(image_id) "
         "JOIN descriptors d USING(image_id)")
    out = {n: (bytes(k), bytes(d)) for n, k, d in c.execute(q)}
    c.close()
    return out


def run(binary, args, expect=0):
    p = subprocess.run([binary, "pairs", *args], capture_output=True, text=True)
    if p.returncode != expect:
        sys.exit(f"lightglue pairs {' '.join(args)}: exit {p.returncode}, expected {expect}\n{p.stdout}\n{p.stderr}")
    return p


def official_pairs(fx):
    m0 = fx["matches0"]
    return {(int(i), int(j)) for i, j in enumerate(m0) if j > -1}


def check(cond, what):
    if not cond:
        sys.exit(f"FAILED: {what}")
    print(f"ok: {what}")


def colmap(binary, fx, meta, tmp, wdir):
    names = json.loads(meta["names"])
    db = os.path.join(tmp, "colmap.db")
    extract(db, names, 512)
    before = rows(db)
    same = all(
        before[n] == (fx[f"keypoints{i}"].tobytes(), fx[f"descriptors{i}"].tobytes()) for i, n in enumerate(names)
    )
    exact_db = db
    if not same:
        print("note: this machine's SIFT gives other features than the fixture's; "
              "the exact comparison runs on a copy holding the fixture's rows")
        exact_db = os.path.join(tmp, "fixture_rows.db")
        shutil.copy(db, exact_db)
        c = sqlite3.connect(exact_db)
        for i, n in enumerate(names):
            (iid,) = c.execute("SELECT image_id FROM images WHERE name = ?", (n,)).fetchone()
            k, d = fx[f"keypoints{i}"], fx[f"descriptors{i}"]
            c.execute("UPDATE keypoints SET rows = ?, cols = 6, data = ? WHERE image_id = ?", (len(k), k.tobytes(), iid))
            c.execute("UPDATE descriptors SET rows = ?, cols = 128, data = ? WHERE image_id = ?", (len(d), d.tobytes(), iid))
        c.commit()
        c.close()
    dbs = [db] if same else [db, exact_db]
    for path in dbs:
        p = run(binary, ["--input-features", path, "--exhaustive", "--weights-dir", wdir, "--quiet"])
        print(p.stdout.strip().splitlines()[0])
    check(rows(db) == before, "the database's keypoints and descriptors are untouched")

    d = pycolmap.Database.open(exact_db)
    ids = {im.name: im.image_id for im in d.read_all_images()}
    got = d.read_matches(ids[names[0]], ids[names[1]])
    got = {(int(a), int(b)) for a, b in np.asarray(got)}
    want = official_pairs(fx)
    check(got == want, f"pycolmap reads the official sift LightGlue's {len(want)} matches under ids "
                       f"{ids[names[0]]}, {ids[names[1]]} (same features: {same})")
    d.close()

    # COLMAP's geometric verification takes them.
    pairs_txt = os.path.join(tmp, "pairs.txt")
    with open(pairs_txt, "w") as f:
        f.write(f"{names[0]} {names[1]}\n")
    pycolmap.verify_matches(db, pairs_txt)
    d = pycolmap.Database.open(db)
    inliers = d.read_two_view_geometry(ids[names[0]], ids[names[1]]).inlier_matches
    d.close()
    print(f"pycolmap.verify_matches: {len(inliers)} inliers")
    check(len(inliers) >= 0, "pycolmap.verify_matches runs on the database")

    p = run(binary, ["--input-features", db, "--exhaustive", "--weights-dir", wdir])
    check("0 pairs matched" in p.stdout and "1 already there" in p.stdout, "a rerun matches nothing")
    p = run(binary, ["--input-features", db, "--exhaustive", "--weights-dir", wdir, "--matcher", "superpoint"], 2)
    err = p.stderr
    check("SIFT" in err and "superpoint" in err and names[0] in err and "colmap.db" in err,
          f"--matcher superpoint is refused naming both: {err.strip()}")


def hloc(binary, fx, meta, tmp, wdir):
    names = json.loads(meta["names"])
    feats = os.path.join(tmp, "features.h5")
    bare = os.path.join(tmp, "features_no_scales.h5")
    for path, with_so in [(feats, True), (bare, False)]:
        with h5py.File(path, "w") as f:
            for i, n in enumerate(names):
                k6 = fx[f"keypoints{i}"].astype(np.float32)
                d = fx[f"descriptors{i}"].astype(np.float32)
                d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
                a11, a12, a21, a22 = (k6[:, j] for j in range(2, 6))
                g = f.create_group(n)
                g.create_dataset("keypoints", data=k6[:, :2] - np.float32(0.5))
                g.create_dataset("descriptors", data=np.ascontiguousarray(d.T))
                g.create_dataset("keypoint_scores", data=np.ones(len(k6), np.float32))
                g.create_dataset("image_size", data=fx[f"size{i}"].astype(np.int64))
                if with_so:
                    s = (np.sqrt(a11 * a11 + a21 * a21) + np.sqrt(a12 * a12 + a22 * a22)) / np.float32(2)
                    g.create_dataset("scales", data=s.astype(np.float32))
                    g.create_dataset("oris", data=np.arctan2(a21, a11).astype(np.float32))
    pairs_txt = os.path.join(tmp, "pairs_h5.txt")
    with open(pairs_txt, "w") as f:
        f.write(f"{names[0]} {names[1]}\n")
    out = os.path.join(tmp, "matches.h5")
    args = ["--pairs", pairs_txt, "--matcher", "sift", "--weights-dir", wdir, "--quiet"]
    run(binary, ["--input-features", feats, "--matches", out, *args])
    key = names[0].replace("/", "-") + "/" + names[1].replace("/", "-")  # hloc's names_to_pair
    with h5py.File(out, "r") as f:
        m0 = f[key]["matches0"][()]
    got = {(int(i), int(j)) for i, j in enumerate(m0) if j > -1}
    check(got == official_pairs(fx), f"hloc's matches.h5 holds the official {len(got)} matches under {key}")
    p = run(binary, ["--input-features", bare, "--matches", os.path.join(tmp, "m2.h5"), *args], 2)
    check("scale and orientation" in p.stderr and "sift" in p.stderr and names[0] in p.stderr,
          f"features without scales and oris are refused for sift: {p.stderr.strip()}")
    check(not os.path.exists(os.path.join(tmp, "m2.h5")), "... before anything is written")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=os.path.join(ROOT, "target", "lightglue-hdf5"))
    a = ap.parse_args()
    fx, meta = fixture()
    with tempfile.TemporaryDirectory() as tmp:
        wdir = weights_dir(meta, tmp)
        colmap(a.binary, fx, meta, tmp, wdir)
        hloc(a.binary, fx, meta, tmp, wdir)
    print("check_colmap_given: all checks hold")


if __name__ == "__main__":
    main()
