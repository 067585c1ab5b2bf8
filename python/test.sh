#!/usr/bin/env bash
# The Python package's tests: builds the wheel with maturin into the shared target directory
# (the library and wgpu are not rebuilt), installs it into a venv under target/, runs pytest
# on python/tests. Installs maturin, pytest and numpy into that venv when missing.
#
#   bash python/test.sh [PYTEST ARGS...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/target/py-venv"
wheels="$root/target/wheels"

[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
if ! "$venv/bin/python" -c "import maturin, pytest, numpy" 2>/dev/null; then
    "$venv/bin/python" -m pip install -q --disable-pip-version-check "maturin>=1.9.4,<2" pytest numpy
fi

rm -f "$wheels"/lightglue_wgpu-*.whl
(cd "$root/python" && CARGO_TARGET_DIR="$root/target" "$venv/bin/maturin" build --release \
    --interpreter "$venv/bin/python" -o "$wheels")
"$venv/bin/python" -m pip install -q --disable-pip-version-check --force-reinstall --no-deps \
    "$wheels"/lightglue_wgpu-*.whl

# From the repository root, so that the source folder python/lightglue_wgpu (which has no
# native module) does not shadow the installed package.
cd "$root"
PYTHONDONTWRITEBYTECODE=1 "$venv/bin/pytest" -p no:cacheprovider -q python/tests "$@"
