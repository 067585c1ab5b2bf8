#!/usr/bin/env bash
# The browser tests: tests/web.rs (the crate built for wasm32-unknown-unknown with wgpu's
# WebGPU backend, run by wasm-bindgen-test-runner in headless Chromium: Chromium's WebGPU on
# SwiftShader, a CPU implementation; Dawn does not reach lavapipe), then the demo page
# (tests/web/page.mjs). Installs only what is missing: the wasm32 target (rustup),
# wasm-bindgen-cli of the version Cargo.lock resolves (cargo install, a few minutes),
# Debian's chromium and chromium-driver, nodejs and npm, npm's playwright-core.
# The capabilities chromedriver starts Chromium with are in webdriver.json (WebGPU needs
# --enable-unsafe-webgpu there).
set -euo pipefail
cd "$(dirname "$0")/.."
export DEBIAN_FRONTEND=noninteractive

rustup target list --installed | grep -qx wasm32-unknown-unknown || rustup target add wasm32-unknown-unknown
version=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/[^0-9.]/, ""); print }' Cargo.lock)
if ! wasm-bindgen-test-runner --version 2>/dev/null | grep -qF "$version"; then
    cargo install wasm-bindgen-cli --version "$version"
fi
dpkg -s chromium chromium-driver >/dev/null 2>&1 ||
    apt-get install -y --no-install-recommends chromium chromium-driver

# A browser has no weights cache: the test embeds the released weights from here.
weights=${LIGHTGLUE_WEIGHTS_DIR:-$HOME/.cache/lightglue-wgpu}/disk_lightglue.safetensors
[ -f "$weights" ] || cargo run --quiet --release -p lightglue-cli -- weights fetch >/dev/null
mkdir -p target/web
cmp -s "$weights" target/web/disk_lightglue.safetensors || cp "$weights" target/web/

export CHROMEDRIVER=${CHROMEDRIVER:-$(command -v chromedriver)}
# SwiftShader compiles each kernel on the CPU: give a test more than the runner's 20 s.
export WASM_BINDGEN_TEST_TIMEOUT=${WASM_BINDGEN_TEST_TIMEOUT:-900}
cargo test --release -p lightglue-wgpu --target wasm32-unknown-unknown --no-default-features --test web

# The demo page (web/), built as its README command does, loaded by playwright-core (npm, no
# browser download: it drives Debian's chromium) from a static server of the test's own.
command -v node >/dev/null && command -v npm >/dev/null ||
    apt-get install -y --no-install-recommends nodejs npm
bash web/build.sh
[ -d target/web/node/node_modules/playwright-core ] ||
    npm install --prefix target/web/node --no-save --no-audit --no-fund playwright-core@1.66
node tests/web/page.mjs
