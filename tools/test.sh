#!/usr/bin/env bash
# Every test of the project, on a fresh Debian 12 machine or a used one: installs what a step
# needs when it is missing (lavapipe where there is no Vulkan driver, the X libraries, HDF5,
# the Python clients, the old Mesa for the loop-limit check; the browser step installs the
# wasm tools and Chromium), runs each step, and ends with the time each took and one line,
# `N passed, N failed`, over everything it ran. The released weights are fetched on first
# use by the tests themselves (the authors' release, else PyPI). Exit status 0 only when
# every step passed. Needs root for the installs (apt-get) and Rust (rustup).
#
#   bash tools/test.sh            every step
#   bash tools/test.sh rust web   only the steps named (see `steps` below)
set -uo pipefail
cd "$(dirname "$0")/.."
export DEBIAN_FRONTEND=noninteractive
logs=target/test-logs
mkdir -p "$logs"

# apt-get install of what is missing; the package lists are fetched once, when a package is
# not found (a fresh machine has none).
apt_install() {
    local missing=()
    for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
    [ ${#missing[@]} -eq 0 ] && return 0
    apt-get install -y --no-install-recommends "${missing[@]}" ||
        { apt-get update && apt-get install -y --no-install-recommends "${missing[@]}"; }
}

# lavapipe when no Vulkan driver is installed, or Debian 12's own Mesa 22 (it cuts long
# shader loops short): tools/install_mesa.sh takes Mesa 25 from bookworm-backports.
vulkan_driver() {
    local mesa
    mesa=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
    if ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json >/dev/null 2>&1 &&
        [[ "$mesa" != 22.* ]]; then
        return 0
    fi
    bash tools/install_mesa.sh
}

python_clients() {
    python3 -c 'import pycolmap, numpy, safetensors, h5py' 2>/dev/null ||
        python3 -m pip install --quiet pycolmap==4.2.1 numpy safetensors h5py
}

# The steps, in order: name, then what it runs.
step_rust() {
    vulkan_driver || return 1
    # The tracking example's window test runs under a virtual X server; winit loads these X
    # libraries at run time.
    apt_install xvfb xauth libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6 libx11-xcb1 || return 1
    # The C ABI's tests build C and C++ programs (AddressSanitizer's runtime comes with gcc)
    # and the examples through pkg-config and CMake.
    apt_install gcc g++ pkg-config cmake || return 1
    # The library, the command and the C ABI: every native member but the Python package
    # (maturin builds it, step python). tools/gpu_check.sh builds with the same selection.
    # --no-fail-fast: one failing test binary must not hide how the others fare.
    cargo test --release --no-fail-fast --workspace --exclude lightglue-web --exclude lightglue-wgpu-python
}
step_gpu_pack() {
    # The GPU check's pack (tools/gpu_check.sh): each device call within 60 MiB with the
    # tracked tree (its budget 20 MiB), so that a change that breaks it fails here, not in
    # the one session lent a GPU. Reuses the rust step's build.
    bash tools/gpu_check.sh --pack-only
}
step_pairs() {
    vulkan_driver && apt_install libhdf5-dev && python_clients || return 1
    # The many-pairs job with hloc's h5 files (the command's feature hdf5), then real
    # clients on what it writes: pycolmap on the database, hloc's own readers on the h5.
    cargo test --release -p lightglue-cli --features hdf5 --test pairs || return 1
    # The command as that test built it (with hdf5), kept aside: target/release/lightglue is
    # rebuilt without it by any later build of the command.
    cargo build --release -p lightglue-cli --features hdf5 || return 1
    cp target/release/lightglue target/lightglue-hdf5
    python3 tests/python/check_colmap.py --binary target/lightglue-hdf5 || return 1
    python3 tests/python/check_h5.py --binary target/lightglue-hdf5 || return 1
    # Features the job did not extract: pycolmap's SIFT in a database and the same in
    # hloc's features.h5, matched by the sift LightGlue (seeded weights) against the
    # official code's matches (tests/fixtures/sift_colmap_sacre.safetensors).
    python3 tests/python/check_colmap_given.py --binary target/lightglue-hdf5
}
step_old_mesa() {
    vulkan_driver || return 1
    # What the main driver reports of its loop budget (none), for the log; then Mesa 22.3.6
    # (Debian 12's own driver), which ends shader loops after 65,535 iterations per
    # invocation, unpacked beside the system driver: the probe, the measured loop models and
    # the guard that refuses what it cannot hold.
    cargo test --release --test lavapipe -- --nocapture loop_budget || return 1
    local icd
    icd=$(bash tools/install_mesa.sh --old target/mesa-22.3.6) || return 1
    VK_DRIVER_FILES="$icd" VK_ICD_FILENAMES="$icd" LIGHTGLUE_EXPECT_LOOP_BUDGET=65535 \
        cargo test --release --test lavapipe -- --include-ignored --nocapture
}
step_python() {
    # The Python package (python/): its wheel built by maturin into target/, installed into
    # target/py-venv, and pytest on python/tests.
    bash python/test.sh
}
step_web() {
    # The crate on WebGPU in headless Chromium, then the demo page.
    bash tools/web_test.sh
}

all_steps=(rust gpu_pack python pairs old_mesa web)
steps=("${all_steps[@]}")
[ $# -gt 0 ] && steps=("$@")

passed=0
failed=0
table=()
for s in "${steps[@]}"; do
    if ! declare -F "step_$s" >/dev/null; then
        echo "test.sh: no step $s (steps: ${all_steps[*]})" >&2
        exit 2
    fi
    echo "=== $s"
    log="$logs/$s.log"
    start=$(date +%s)
    "step_$s" 2>&1 | tee "$log"
    rc=${PIPESTATUS[0]}
    took=$(($(date +%s) - start))
    # Tests counted from the runners' own summaries (cargo's and wasm-bindgen's `test
    # result:` lines, pytest's last line); a step with none counts as one test.
    read -r p f found < <(python3 - "$log" <<'PY'
import re, sys
text = open(sys.argv[1], errors="replace").read()
p = f = 0
found = False
for m in re.finditer(r"^test result: \w+\. (\d+) passed; (\d+) failed", text, re.M):
    p += int(m[1]); f += int(m[2]); found = True
for line in re.findall(r"^=* ?(\d+ (?:passed|failed|error).*) in [\d.]+s\b.*$", text, re.M):
    for n, what in re.findall(r"(\d+) (passed|failed|error)", line):
        found = True
        if what == "passed":
            p += int(n)
        else:
            f += int(n)
print(p, f, int(found))
PY
    )
    if [ "$found" = 0 ]; then
        [ "$rc" -eq 0 ] && p=1 f=0 || p=0 f=1
    elif [ "$rc" -ne 0 ] && [ "$f" -eq 0 ]; then
        # It failed outside a test (a build error, a client check): count that.
        f=1
    fi
    passed=$((passed + p))
    failed=$((failed + f))
    status=ok
    [ "$rc" -eq 0 ] || status="FAILED (exit $rc)"
    table+=("$(printf '%-10s %6ss %6s passed %4s failed  %s' "$s" "$took" "$p" "$f" "$status")")
done

echo
echo "=== steps (logs in $logs)"
printf '%s\n' "${table[@]}"
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ]
