#!/usr/bin/env bash
# Installs the C ABI where a native build finds it:
#   PREFIX/include/lightglue.h, lightglue.hpp
#   PREFIX/lib/liblightglue.so (.dylib on macOS), liblightglue.a
#   PREFIX/lib/pkgconfig/lightglue.pc, lightglue-static.pc
#   PREFIX/lib/cmake/lightglue/lightglueConfig.cmake, lightglueConfigVersion.cmake
#
#   bash capi/install.sh PREFIX            # builds first: cargo build --release -p lightglue-c
#   bash capi/install.sh PREFIX --no-build # installs what target/release holds
#   bash capi/install.sh PREFIX --lib-dir DIR  # installs the libraries in DIR, no build
#     (cargo test leaves the ones it built in target/release/deps: only a build of
#     lightglue-c itself copies them up to target/release)
set -euo pipefail

usage() { echo "usage: $0 PREFIX [--no-build | --lib-dir DIR]" >&2; exit 2; }
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(dirname "$here")
[[ $# -ge 1 ]] || usage
prefix_arg=$1
shift
build=1
target="${CARGO_TARGET_DIR:-$root/target}/release"
case "$*" in
    "") ;;
    --no-build) build=0 ;;
    --lib-dir\ *) [[ $# -eq 2 ]] || usage; build=0; target=$2 ;;
    *) usage ;;
esac
prefix=$(mkdir -p "$prefix_arg" && cd "$prefix_arg" && pwd)

if [[ $build == 1 ]]; then
    cargo build --release -p lightglue-c --manifest-path "$root/Cargo.toml"
fi
shared="$target/liblightglue.so"
[[ "$(uname)" == Darwin ]] && shared="$target/liblightglue.dylib"
for f in "$shared" "$target/liblightglue.a"; do
    [[ -f "$f" ]] || { echo "$0: $f is missing: build with cargo build --release -p lightglue-c" >&2; exit 1; }
done
version=$(sed -n 's/^version = "\(.*\)"/\1/p' "$here/Cargo.toml" | head -n 1)
# What the Rust standard library needs beside a static liblightglue.a (rustc's
# --print native-static-libs on Linux; libSystem covers them on macOS).
native="-lpthread -ldl -lm -lrt -lutil -lgcc_s -lc"
[[ "$(uname)" == Darwin ]] && native="-framework CoreFoundation -framework Metal -framework QuartzCore -lobjc"

install -d "$prefix/include" "$prefix/lib/pkgconfig" "$prefix/lib/cmake/lightglue"
install -m 644 "$here/include/lightglue.h" "$here/include/lightglue.hpp" "$prefix/include/"
install -m 755 "$shared" "$prefix/lib/"
install -m 644 "$target/liblightglue.a" "$prefix/lib/"
for pc in lightglue lightglue-static; do
    sed -e "s|@PREFIX@|$prefix|" -e "s|@VERSION@|$version|" -e "s|@NATIVE_LIBS@|$native|" \
        "$here/$pc.pc.in" > "$prefix/lib/pkgconfig/$pc.pc"
done
install -m 644 "$here/cmake/lightglueConfig.cmake" "$prefix/lib/cmake/lightglue/"
sed "s|@VERSION@|$version|" "$here/cmake/lightglueConfigVersion.cmake.in" \
    > "$prefix/lib/cmake/lightglue/lightglueConfigVersion.cmake"
echo "installed lightglue $version in $prefix"
