#!/usr/bin/env bash
# Builds the demo page: the module for wasm32 (web/src/lib.rs) through wasm-bindgen into
# web/pkg, and the released DISK, ALIKED-n16 and their LightGlue weights into web/weights
# (DISK's as F16: half the download, the same matches, tests/api.rs). Both folders are
# ignored by git. Then serve the repository's root with any static server and open /web/:
#
#   bash web/build.sh && python3 -m http.server 8000     # http://localhost:8000/web/
#
# Needs the wasm32 target and wasm-bindgen-cli of Cargo.lock's version (tools/web_test.sh
# installs both) and the weights in the cache (tools/fetch_weights.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --target wasm32-unknown-unknown -p lightglue-web
wasm-bindgen --target web --no-typescript --out-dir web/pkg \
    target/wasm32-unknown-unknown/release/lightglue_web.wasm
cache=${LIGHTGLUE_WEIGHTS_DIR:-$HOME/.cache/lightglue-wgpu}
mkdir -p web/weights
# F16 where it changes no match: DISK and its LightGlue (the fixtures and the bundled pair give
# the same matches); ALIKED's keypoints and one match in 467 of the bundled pair move with F16
# weights, so ALIKED and its LightGlue stay F32.
for name in disk_depth:f16 disk_lightglue:f16 aliked_n16:f32 aliked_lightglue:f32; do
    src=$cache/${name%%:*}.safetensors
    [ -f "$src" ] || { echo "web/build.sh: no $src; run tools/fetch_weights.sh" >&2; exit 1; }
    dst=web/weights/${name%%:*}.${name##*:}.safetensors
    [ "$dst" -nt "$src" ] && continue
    if [ "${name##*:}" = f16 ]; then python3 tools/f16_weights.py "$src" "$dst"; else cp "$src" "$dst"; fi
done
# SuperPoint and its LightGlue come from GitHub only (no PyPI wheel has them): copied when the
# cache has them (`lightglue weights fetch superpoint superpoint_lightglue`), else the page
# says so when ?extractor=superpoint asks for them.
for name in superpoint superpoint_lightglue; do
    src=$cache/$name.safetensors
    if [ -f "$src" ]; then cp "$src" "web/weights/$name.f32.safetensors"; fi
done
size() { du -b "$1" | cut -f1; }
echo "web/pkg/lightglue_web_bg.wasm: $(size web/pkg/lightglue_web_bg.wasm) bytes," \
    "web/pkg/lightglue_web.js: $(size web/pkg/lightglue_web.js) bytes"
for f in web/weights/*.safetensors; do echo "$f: $(size "$f") bytes"; done
