#!/usr/bin/env bash
# Installs the pinned cargo-fuzz if it is missing (scripts/fuzz.sh calls this).
set -euo pipefail
CARGO_FUZZ_VERSION="${CARGO_FUZZ_VERSION:-0.13.2}"
if cargo fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    exit 0
fi
echo "installing cargo-fuzz $CARGO_FUZZ_VERSION" >&2
cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked \
    || cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION"
