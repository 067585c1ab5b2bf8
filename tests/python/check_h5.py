#!/usr/bin/env python3
"""hloc's own readers on `lightglue pairs`' h5 files (h5py from PyPI; no torch needed).

1. Runs `lightglue pairs --database --h5 --json` on the bundled sacre_coeur pair, one image in a
   sub-folder (its group nests) and the pair named as `sacre_coeur2.jpg sub/sacre_coeur1.jpg`.
2. Reads features.h5 and matches.h5 with hloc's functions (copied below from
   cvg/Hierarchical-Localization, hloc/utils/io.py and hloc/utils/parsers.py at commit
   c13273b) and checks them against the JSON report and the COLMAP database of the same run:
   dtypes and shapes as hloc writes them (extract_features.main, match_features.writer_fn),
   keypoints without COLMAP's +0.5, matches found both ways round, what hloc's
   FeaturePairsDataset would load.
3. Reruns: nothing to do, nothing duplicated; a rerun with --h5-half is refused.

Usage: python3 tests/python/check_h5.py [--binary target/release/lightglue]
(default: builds it with `cargo build --release --features cli,hdf5 --bin lightglue`).
Exit status 0 when every check holds.
"""

import argparse
import glob
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile

import h5py
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MAX_IMAGE_ID = 2147483647
NAME0, NAME1 = "sacre_coeur2.jpg", "sub/sacre_coeur1.jpg"


# --- hloc/utils/parsers.py and hloc/utils/io.py (c13273b), verbatim but for the imports ---
def names_to_pair(name0, name1, separator="/"):
    return separator.join((name0.replace("/", "-"), name1.replace("/", "-")))


def names_to_pair_old(name0, name1):
    return names_to_pair(name0, name1, separator="_")


def list_h5_names(path):
    names = []
    with h5py.File(str(path), "r", libver="latest") as fd:

        def visit_fn(_, obj):
            if isinstance(obj, h5py.Dataset):
                names.append(obj.parent.name.strip("/"))

        fd.visititems(visit_fn)
    return list(set(names))


def get_keypoints(path, name, return_uncertainty=False):
    with h5py.File(str(path), "r", libver="latest") as hfile:
        dset = hfile[name]["keypoints"]
        p = dset.__array__()
        uncertainty = dset.attrs.get("uncertainty")
    if return_uncertainty:
        return p, uncertainty
    return p


def find_pair(hfile, name0, name1):
    pair = names_to_pair(name0, name1)
    if pair in hfile:
        return pair, False
    pair = names_to_pair(name1, name0)
    if pair in hfile:
        return pair, True
    # older, less efficient format
    pair = names_to_pair_old(name0, name1)
    if pair in hfile:
        return pair, False
    pair = names_to_pair_old(name1, name0)
    if pair in hfile:
        return pair, True
    raise ValueError(
        f"Could not find pair {(name0, name1)}... "
        "Maybe you matched with a different list of pairs? "
    )


def get_matches(path, name0, name1):
    with h5py.File(str(path), "r", libver="latest") as hfile:
        pair, reverse = find_pair(hfile, name0, name1)
        matches = hfile[pair]["matches0"].__array__()
        scores = hfile[pair]["matching_scores0"].__array__()
    idx = np.where(matches != -1)[0]
    matches = np.stack([idx, matches[idx]], -1)
    if reverse:
        matches = np.flip(matches, -1)
    scores = scores[idx]
    return matches, scores


# --- end of hloc's code ---

FAILS = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what, flush=True)
    if not ok:
        FAILS.append(what)


def build_binary():
    subprocess.run(
        ["cargo", "build", "--release", "--features", "cli,hdf5", "--bin", "lightglue"],
        cwd=ROOT,
        check=True,
    )
    return os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "lightglue")


def database(db):
    con = sqlite3.connect(db)
    ids = dict(con.execute("SELECT name, image_id FROM images"))
    sizes = {
        n: (w, h)
        for n, w, h in con.execute(
            "SELECT images.name, width, height FROM images JOIN cameras USING (camera_id)"
        )
    }
    kps = {
        i: np.frombuffer(d, "<f4").reshape(r, 2)
        for i, r, d in con.execute("SELECT image_id, rows, data FROM keypoints")
    }
    ms = {
        p: np.frombuffer(d, "<u4").reshape(r, 2)
        for p, r, d in con.execute("SELECT pair_id, rows, data FROM matches")
    }
    con.close()
    return ids, sizes, kps, ms


def h5_tree(path):
    """(name, dtype, shape) of every dataset, for the no-duplicates check."""
    out = []
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda n, o: out.append((n, str(o.dtype), o.shape))
            if isinstance(o, h5py.Dataset)
            else None
        )
    return sorted(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", help="the lightglue executable (default: build it)")
    ap.add_argument("--keep", help="keep the work files in this folder")
    ap.add_argument("--max-keypoints", default="512")
    args = ap.parse_args()
    binary = args.binary or build_binary()
    work = args.keep or tempfile.mkdtemp(prefix="lg-h5-")
    images = os.path.join(work, "images")
    for n, src in ((NAME0, "sacre_coeur2.jpg"), (NAME1, "sacre_coeur1.jpg")):
        os.makedirs(os.path.dirname(os.path.join(images, n)), exist_ok=True)
        shutil.copyfile(os.path.join(ROOT, "assets", src), os.path.join(images, n))
    pairs = os.path.join(work, "pairs.txt")
    with open(pairs, "w") as f:
        f.write(f"{NAME0} {NAME1}\n")
    db, h5, js = (os.path.join(work, p) for p in ("o.db", "h5", "json"))
    for p in (db, h5, js):
        if os.path.isdir(p):
            shutil.rmtree(p)
        elif os.path.exists(p):
            os.remove(p)
    print("h5py", h5py.__version__, "HDF5", h5py.version.hdf5_version, flush=True)
    cmd = [binary, "pairs", "--images", images, "--pairs", pairs, "--database", db, "--h5", h5]
    cmd += ["--max-keypoints", args.max_keypoints]
    subprocess.run(cmd + ["--json", js], check=True)
    feats, matches = os.path.join(h5, "features.h5"), os.path.join(h5, "matches.h5")
    (report_path,) = glob.glob(os.path.join(js, "*.json"))
    with open(report_path) as f:
        report = json.load(f)
    ids, sizes, db_kps, db_ms = database(db)

    check(sorted(list_h5_names(feats)) == sorted([NAME0, NAME1]), "list_h5_names: both images")
    with h5py.File(feats, "r", libver="latest") as f:
        check("sub" in f and "sacre_coeur1.jpg" in f["sub"], "a name with '/' nests groups")
        for i, name in enumerate((NAME0, NAME1)):
            g = f[name]
            n = report[f"image{i}"]["keypoints"]
            want = {
                "keypoints": ("float32", (n, 2)),
                "descriptors": ("float32", (128, n)),
                "keypoint_scores": ("float32", (n,)),
                "image_size": ("int64", (2,)),
            }
            got = {k: (str(v.dtype), v.shape) for k, v in g.items()}
            check(got == want, f"{name}: datasets {got}")
            w, h = (int(v) for v in g["image_size"][()])
            check((w, h) == sizes[name], f"{name}: image_size {w}x{h} is the camera's")
            d = g["descriptors"][()]
            check(np.allclose(np.linalg.norm(d, axis=0), 1, atol=1e-4), f"{name}: unit descriptors [D, N]")
            # What hloc's FeaturePairsDataset (match_features.py) hands to LightGlue.
            data = {k + "0": np.asarray(v.__array__(), np.float32) for k, v in g.items()}
            image0 = np.empty((1,) + tuple(g["image_size"])[::-1])
            check(
                data["keypoints0"].shape == (n, 2) and image0.shape == (1, h, w),
                f"{name}: FeaturePairsDataset's keypoints0 and image0",
            )
    for i, name in enumerate((NAME0, NAME1)):
        kp, unc = get_keypoints(feats, name, return_uncertainty=True)
        check(
            isinstance(unc, np.float32) and unc > 0,
            f"{name}: keypoints' uncertainty attribute {unc!r}",
        )
        rep = np.asarray(report[f"keypoints{i}"], np.float32)
        check(
            np.abs(kp - rep).max() <= 6e-4,
            f"{name}: keypoints are the report's (OpenCV convention, no +0.5)",
        )
        check(
            np.array_equal(kp + np.float32(0.5), db_kps[ids[name]]),
            f"{name}: keypoints + 0.5 are the database's, bit for bit",
        )

    m, s = get_matches(matches, NAME0, NAME1)
    rep_m = np.asarray(report["matches"], np.int64).reshape(-1, 2)
    check(np.array_equal(m, rep_m), f"get_matches: the report's {len(rep_m)} matches")
    check(
        np.allclose(s.astype(np.float32), report["scores"], rtol=1e-3, atol=1e-3),
        "get_matches: the report's scores (float16)",
    )
    with h5py.File(matches, "r", libver="latest") as f:
        key = names_to_pair(NAME0, NAME1)
        check(key == "sacre_coeur2.jpg/sub-sacre_coeur1.jpg" and key in f, f"pair key {key}")
        g = f[key]
        got = {k: (str(v.dtype), v.shape) for k, v in g.items()}
        n0 = report["image0"]["keypoints"]
        want = {"matches0": ("int16", (n0,)), "matching_scores0": ("float16", (n0,))}
        check(got == want, f"pair datasets {got}")
    mr, sr = get_matches(matches, NAME1, NAME0)
    check(np.array_equal(mr, m[:, ::-1]) and np.array_equal(sr, s), "reversed lookup flips")
    a, b = ids[NAME0], ids[NAME1]
    pid = min(a, b) * MAX_IMAGE_ID + max(a, b)
    db_m = db_ms[pid] if a < b else db_ms[pid][:, ::-1]
    check(np.array_equal(db_m, m), "the database holds the same matches")

    before = (h5_tree(feats), h5_tree(matches))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    check("1 already in" in out.stderr, "a rerun finds the pair done")
    check((h5_tree(feats), h5_tree(matches)) == before, "a rerun writes nothing twice")
    out = subprocess.run(cmd + ["--h5-half"], capture_output=True, text=True)
    check(
        out.returncode == 1 and "h5_floats" in out.stderr,
        f"a rerun with other settings is refused: {out.stderr.strip()}",
    )
    if FAILS:
        print(f"{len(FAILS)} failed")
        return 1
    print("all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
