#!/usr/bin/env bash
# Every test of the project, in CI's order. Run from anywhere: scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "set-up"
scripts/setup.sh

step "format"
cargo fmt --all -- --check

step "clippy"
cargo clippy --workspace --all-targets -- -D warnings

step "native tests"
cargo test --workspace

step "wasm32 build of dcbf-core and dcbf-web"
cargo build --release --target wasm32-unknown-unknown -p dcbf-core -p dcbf-web

step "dcbf-core and dcbf-web tests under wasm32 in Node"
cargo test --release --target wasm32-unknown-unknown -p dcbf-core -p dcbf-web

step "all tests passed"
