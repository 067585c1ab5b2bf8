#!/usr/bin/env bash
# Runs this crate's extractor bench (each ALIKED model, DISK and SuperPoint, on lavapipe or
# whatever adapter wgpu picks) and the official ALIKED and SuperPoint (superpoint.py from the
# cvg/LightGlue mirror, the same seeded weights: tools/reference_superpoint.py) on the CPU back
# to back on the same images and cores, and prints one table with the ratio ours/theirs per
# case.
#
#   tools/bench_aliked.sh [--models aliked-n16,disk,superpoint] [--sizes 640x480,1024x768] [--repeats 3]
#
# PYTHON selects the interpreter (default: /work/pyenv/bin/python if present, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."
models=aliked-n16,aliked-n16rot,aliked-n32,aliked-t16,disk,superpoint
sizes=640x480,1024x768
repeats=3
while [ $# -gt 0 ]; do
  case "$1" in
    --models) models=$2; shift 2 ;;
    --sizes) sizes=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
PYTHON=${PYTHON:-$( [ -x /work/pyenv/bin/python ] && echo /work/pyenv/bin/python || echo python3 )}
threads=${LP_NUM_THREADS:-$(nproc)}
official=$(echo "$models" | tr ',' '\n' | { grep '^aliked' || true; } | paste -sd, -)

LGW_BENCH_MODELS=$models LGW_BENCH_SIZES=$sizes LGW_BENCH_REPS=$repeats cargo bench --bench aliked
[ -n "$official" ] && "$PYTHON" tools/bench_aliked_reference.py --models "$official" --sizes "$sizes" \
    --repeats "$repeats" --threads "$threads"
# After ALIKED's: it adds its rows to target/bench/aliked_reference.json.
if echo "$models" | tr ',' '\n' | grep -qx superpoint; then
  "$PYTHON" tools/reference_superpoint.py --bench --sizes "$sizes" --repeats "$repeats" --threads "$threads"
fi

"$PYTHON" - <<'PY'
import json
ours = json.load(open("target/bench/aliked.json"))
try:
    theirs = {(c["extractor"], tuple(c["size"])): c for c in json.load(open("target/bench/aliked_reference.json"))["cases"]}
except FileNotFoundError:
    theirs = {}
print(f"\n{ours['adapter']} ({ours['driver']})")
print(f"| extractor | size | ours ms | keypoints | official CPU ms | keypoints | ours / official |")
print(f"|---|---|---|---|---|---|---|")
for c in ours["cases"]:
    t = theirs.get((c["extractor"], tuple(c["size"])))
    ratio = f"{c['median_ms'] / t['median_ms']:.2f}" if t else "—"
    tm = f"{t['median_ms']:.0f}" if t else "—"
    tk = t["keypoints"] if t else "—"
    print(f"| {c['extractor']} | {c['size'][0]}×{c['size'][1]} | {c['median_ms']:.0f} | {c['keypoints']} | {tm} | {tk} | {ratio} |")
PY
