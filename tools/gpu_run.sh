#!/usr/bin/env bash
# The GPU check, on a machine with an NVIDIA GPU, PyTorch and no Rust (see tools/gpu_check.sh,
# which packs what this needs). Under 10 minutes (its steps time out after 190 + 150 + 60 + 40 +
# 120 s):
#   1. the matcher's parity tests (tests/matcher.rs, DISK fixtures) on the GPU's Vulkan driver;
#   2. the matcher bench (benches/matcher.rs) at 1024, 2048 and 4096 points, batches (2b), and
#      the real-time frame bench (benches/frame.rs, DISK at 512 and 1024 keypoints, 2c);
#   3. the official PyTorch matcher on CUDA (fp32, flash, flash + mixed precision) on the
#      same features and the same weights (tools/bench_reference.py);
#   4. one table of both, ours/theirs per case (tools/bench_table.py).
# Writes its logs and tables to $OUT (or /tmp/gpu-check-out). A failing step is reported and
# the next one still runs; the exit status says whether all passed.
#
#   bash tools/gpu_run.sh target/gpu-check
set -uo pipefail
cd "$(dirname "$0")/.."
pack=${1:-target/gpu-check}
out=${OUT:-/tmp/gpu-check-out}
work=/tmp/lightglue-gpu-check
mkdir -p "$out" "$work/weights"
status=0
step() { echo; echo "== $*"; }

xz -dc "$pack/disk_lightglue.safetensors.xz" >"$work/weights/disk_lightglue.safetensors"
xz -dc "$pack/disk_depth.safetensors.xz" >"$work/weights/disk_depth.safetensors"
for b in matcher-tests matcher-bench frame-bench; do
    xz -dc "$pack/$b.xz" >"$work/$b" && chmod +x "$work/$b"
done
if ! ldconfig -p | grep -q 'libvulkan.so.1'; then
    for f in "$pack"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$nvidia_icd" ]; then
    export VK_DRIVER_FILES=$nvidia_icd VK_ICD_FILENAMES=$nvidia_icd
fi
# The binaries find fixtures under CARGO_MANIFEST_DIR and weights in LIGHTGLUE_WEIGHTS_DIR.
export CARGO_MANIFEST_DIR=$PWD LIGHTGLUE_WEIGHTS_DIR=$work/weights WGPU_BACKEND=vulkan

step "GPU"
nvidia-smi -L 2>&1 | tee "$out/gpu.txt"

step "1. parity tests on the Vulkan driver (DISK fixtures; the ALIKED weights do not travel)"
timeout 190 "$work/matcher-tests" --skip aliked --test-threads 2 2>&1 | tee "$out/parity.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "parity tests FAILED"; status=1; }

# gpu-f16: the gpu kernels with f16 activations; the bench skips it where the Vulkan device
# has no SHADER_F16.
step "2. our bench, the kernel variants (gpu, gpu with f16 activations, cpu) side by side"
LGW_BENCH_SIZES=1024,2048,4096 LGW_BENCH_REPS=3 LGW_BENCH_KERNELS=gpu,gpu-f16,cpu timeout 150 "$work/matcher-bench" --bench 2>&1 |
    tee "$out/bench.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "bench FAILED"; status=1; }
cp target/bench/matcher.json "$out/" 2>/dev/null

step "2b. batches (match_batch) against one pair at a time, tiled kernels"
LGW_BENCH_BATCH=1,4,16,64 LGW_BENCH_SIZES=512,1024 LGW_BENCH_KERNELS=gpu timeout 60 "$work/matcher-bench" --bench 2>&1 |
    tee "$out/batch.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "batch bench FAILED"; status=1; }
cp target/bench/matcher_batch.json "$out/" 2>/dev/null

step "2c. real-time frames: DISK extraction, match into GpuMatches, draw, per frame (640×480)"
LGW_BENCH_MODELS=disk LGW_BENCH_SIZES=512,1024 LGW_BENCH_FRAMES=20 timeout 40 "$work/frame-bench" --bench 2>&1 |
    tee "$out/frame.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "frame bench FAILED"; status=1; }
cp target/bench/frame.json "$out/" 2>/dev/null

step "3. the official matcher on CUDA"
PYTHONPATH=$pack PYTHONUNBUFFERED=1 timeout 120 python3 tools/bench_reference.py --device cuda \
    --sizes 1024,2048,4096 --repeats 5 --weights "$work/weights/disk_lightglue.safetensors" \
    --out "$out/reference.json" 2>&1 | tee "$out/reference.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "official bench FAILED"; status=1; }

step "4. side by side"
python3 tools/bench_table.py "$out/matcher.json" "$out/reference.json" 2>&1 | tee "$out/table.md"
exit $status
