#!/usr/bin/env bash
# Soak of the batched pairs job: every two of N small views (142 make 10,011 pairs) matched
# with `--batch B` into a COLMAP database, the job logging its resident memory and GPU
# workspace bytes after every commit (LIGHTGLUE_WGPU_SOAK_LOG); then a summary of both along
# the run, whether they stay flat, and a count check of the database.
#
#   tools/soak_pairs.sh [--images 142] [--batch 16] [--max-keypoints 64] [--kernels tiled]
#                       [--out target/soak]
#
# Needs `cargo build --release --features cli,colmap --bin lightglue` and Python with Pillow
# (PYTHON; default /work/pyenv/bin/python if present, else python3; tools/requirements.txt
# has it). Views: crops of the bundled photos at shifted offsets, 160 × 120.
set -euo pipefail
cd "$(dirname "$0")/.."
images=142
batch=16
kpts=64
kernels=tiled
out=target/soak
while [ $# -gt 0 ]; do
  case "$1" in
    --images) images=$2; shift 2 ;;
    --batch) batch=$2; shift 2 ;;
    --max-keypoints) kpts=$2; shift 2 ;;
    --kernels) kernels=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
PYTHON=${PYTHON:-$( [ -x /work/pyenv/bin/python ] && echo /work/pyenv/bin/python || echo python3 )}
bin=target/release/lightglue
[ -x "$bin" ] || { echo "build it first: cargo build --release --features cli,colmap --bin lightglue" >&2; exit 2; }
rm -rf "$out"
mkdir -p "$out/images"
"$PYTHON" - "$out/images" "$images" <<'PY'
import sys
from pathlib import Path
from PIL import Image
out, n = Path(sys.argv[1]), int(sys.argv[2])
photos = [Image.open(f"assets/{p}").convert("RGB") for p in
          ("DSC_0410.JPG", "DSC_0411.JPG", "sacre_coeur1.jpg", "sacre_coeur2.jpg")]
for k in range(n):
    img = photos[k % 4]
    w, h = img.size
    cw, ch = w // 2, h // 2
    x = (k * 37) % (w - cw)
    y = (k * 23) % (h - ch)
    img.crop((x, y, x + cw, y + ch)).resize((160, 120)).save(out / f"v{k:03d}.jpg", quality=90)
PY
log="$out/memory.log"
start=$(date +%s)
LIGHTGLUE_KERNELS=$kernels LIGHTGLUE_WGPU_SOAK_LOG=$log "$bin" pairs --quiet \
  --images "$out/images" --exhaustive --database "$out/soak.db" --batch "$batch" \
  --max-keypoints "$kpts" --resize 0 | tee "$out/job.txt"
end=$(date +%s)
"$PYTHON" - "$log" "$out/soak.db" "$images" "$((end - start))" <<'PY'
import sqlite3, sys
log, db, n, secs = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
rows = [tuple(map(int, l.split())) for l in open(log) if l.strip()]
pairs = n * (n - 1) // 2
done = rows[-1][0]
print(f"{done} of {pairs} pairs in {secs} s; {len(rows)} samples (one per commit)")
# Flat: after the first tenth (workspaces and caches warm), the largest value against the
# value at that point.
warm = [r for r in rows if r[0] >= pairs // 10] or rows
for name, col in (("resident memory (KiB)", 1), ("GPU workspace bytes", 2)):
    v = [r[col] for r in warm]
    print(f"{name}: at {warm[0][0]} pairs {v[0]}, at the end {v[-1]}, min {min(v)}, max {max(v)}, "
          f"growth from the first tenth to the end {100.0 * (v[-1] - v[0]) / max(v[0], 1):+.1f} %")
    for frac in (0.1, 0.25, 0.5, 0.75, 1.0):
        r = min(rows, key=lambda r: abs(r[0] - frac * pairs))
        print(f"    at {r[0]:>6} pairs: {r[col]}")
c = sqlite3.connect(db)
m = c.execute("select count(*) from matches").fetchone()[0]
print(f"database: {m} match rows for {pairs} pairs")
PY
