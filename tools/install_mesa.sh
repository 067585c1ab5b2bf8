#!/usr/bin/env bash
# Installs Mesa's software Vulkan driver (lavapipe), the adapter the GPU tests run on where
# there is no GPU. On Debian 12 it comes from bookworm-backports (Mesa 25): bookworm's own
# Mesa 22.3.6 silently ends shader loops after 65,535 iterations per invocation (see
# tests/lavapipe.rs). Elsewhere, the distribution's package.
#
#   tools/install_mesa.sh              install the system driver (root)
#   tools/install_mesa.sh --old DIR    also unpack Mesa 22.3.6 into DIR (no install) and print
#                                      the path of an ICD file for VK_DRIVER_FILES
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive
OLD_VERSION=22.3.6-1+deb12u2

codename=$( . /etc/os-release && echo "${VERSION_CODENAME:-}")

if [ "${1:-}" = "--old" ]; then
    dir=$(mkdir -p "$2" && cd "$2" && pwd)
    icd="$dir/lvp_icd.json"
    if [ ! -f "$icd" ]; then
        (cd "$dir" && apt-get download "mesa-vulkan-drivers=$OLD_VERSION" >&2)
        dpkg-deb -x "$dir"/mesa-vulkan-drivers_*.deb "$dir/root"
        lib="$dir/root/usr/lib/x86_64-linux-gnu/libvulkan_lvp.so"
        [ -f "$lib" ] || { echo "no libvulkan_lvp.so in the old package" >&2; exit 1; }
        # The ICD must name the unpacked library by its absolute path.
        printf '{"file_format_version": "1.0.0", "ICD": {"library_path": "%s", "api_version": "1.1.230"}}\n' \
            "$lib" >"$icd"
    fi
    echo "$icd"
    exit 0
fi

if [ "$codename" = bookworm ]; then
    # Add the backports suite from the archive the machine's own entries name.
    uri=$(grep -hsE '^URIs:' /etc/apt/sources.list.d/*.sources | awk '{print $2}' | grep -v security | head -n1 || true)
    [ -n "$uri" ] || uri=$(grep -hsE '^deb ' /etc/apt/sources.list | awk '{print $2}' | grep -v security | head -n1 || true)
    [ -n "$uri" ] || uri=http://deb.debian.org/debian
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        cat >/etc/apt/sources.list.d/bookworm-backports.sources <<SRC
Types: deb
URIs: $uri
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
    fi
    apt-get update
    # libdrm comes along from backports as mesa-vulkan-drivers needs it.
    apt-get install -y --no-install-recommends -t bookworm-backports mesa-vulkan-drivers
else
    apt-get update
    apt-get install -y --no-install-recommends mesa-vulkan-drivers
fi
dpkg-query -W -f='installed ${Package} ${Version}\n' mesa-vulkan-drivers
