#!/usr/bin/env bash
# Builds the Python bindings (teleop_protocol) and runs their tests, from a fresh clone.
#
#   bindings/python/ci.sh [PYTEST ARGS...]
#
# 1. cargo fmt --check and clippy -D warnings of the bindings crate (its own workspace);
# 2. a venv in bindings/python/target/venv with maturin, pytest and eclipse-zenoh 1.10.2
#    (the Rust stations' zenoh version);
# 3. maturin build --release, and the wheel installed in the venv;
# 4. pytest tests/: round trips and errors, the golden vectors shared with
#    protocol/tests/wire_format.rs, and the end-to-end test of examples/device_driver.py
#    against the real master-station and slave-station from $TELEOP_BIN_DIR (default
#    <repo>/target/release: build them first with `cargo build --release --bins`, or that
#    test is skipped, saying so).
#
# Environment: PYTHON (the interpreter for the venv, default python3), TELEOP_BIN_DIR.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
manifest="$here/Cargo.toml"
venv="$here/target/venv"

echo "== bindings/python: cargo fmt --check, clippy"
cargo fmt --manifest-path "$manifest" -- --check
cargo clippy --release --manifest-path "$manifest" -- -D warnings

echo "== bindings/python: venv $venv"
if [ ! -x "$venv/bin/python" ]; then
    "${PYTHON:-python3}" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    "maturin>=1.9.4,<2" pytest "eclipse-zenoh==1.10.2"

echo "== bindings/python: maturin build --release"
wheels="$here/target/wheels"
rm -f "$wheels"/teleop_protocol-*.whl
(cd "$here" && "$venv/bin/maturin" build --release --out "$wheels")
shopt -s nullglob
built=("$wheels"/teleop_protocol-*.whl)
if [ "${#built[@]}" -ne 1 ]; then
    echo "expected one wheel in $wheels, found ${#built[@]}" >&2
    exit 1
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall \
    --no-deps "${built[0]}"

echo "== bindings/python: pytest"
cd "$here"
TELEOP_BIN_DIR="${TELEOP_BIN_DIR:-$root/target/release}" \
    "$venv/bin/python" -m pytest -ra tests "$@"
