#!/usr/bin/env bash
# Runs this crate's matcher bench and the official PyTorch matcher back to back on the same
# features and prints one table with the ratio ours/theirs per case. Ratios measured in the
# same run are the only speed claims we make.
#
#   tools/bench_compare.sh [--sizes 512,1024,2048] [--repeats 3] [--device cpu|cuda]
#
# PYTHON selects the interpreter (default: /work/pyenv/bin/python if present, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."
sizes=512,1024,2048,4096
repeats=3
device=cpu
while [ $# -gt 0 ]; do
  case "$1" in
    --sizes) sizes=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    --device) device=$2; shift 2 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
PYTHON=${PYTHON:-$( [ -x /work/pyenv/bin/python ] && echo /work/pyenv/bin/python || echo python3 )}
threads=${LP_NUM_THREADS:-$(nproc)}

LGW_BENCH_SIZES=$sizes LGW_BENCH_REPS=$repeats cargo bench --bench matcher
"$PYTHON" tools/bench_reference.py --sizes "$sizes" --repeats "$repeats" --threads "$threads" --device "$device"

"$PYTHON" tools/bench_table.py target/bench/matcher.json target/bench/reference.json
