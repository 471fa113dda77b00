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

step "docs (rustdoc, warnings denied)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

step "native tests"
cargo test --workspace

step "the Python package: its wheel (maturin) and its tests (pytest, torch and qpth)"
venv=$(scripts/python-env.sh)
rm -rf target/wheels
(cd python && "${venv}/bin/maturin" build --release --quiet --out ../target/wheels)
"${venv}/bin/pip" install --quiet --disable-pip-version-check --force-reinstall --no-deps target/wheels/dcbf-*.whl
# The trainer runs a model exported from PyTorch (a debug build: its dependencies are warm).
cargo build --quiet -p dcbf-trainer --bin trainer
DCBF_TRAINER=target/debug/trainer "${venv}/bin/python" -m pytest -q -p no:cacheprovider python/tests

step "wasm32 build of dcbf-core and dcbf-web"
cargo build --release --target wasm32-unknown-unknown -p dcbf-core -p dcbf-web

step "dcbf-core and dcbf-web tests under wasm32 in Node"
cargo test --release --target wasm32-unknown-unknown -p dcbf-core -p dcbf-web

step "the live demo in headless Chromium (Playwright)"
scripts/serve.sh --build-only
artifacts=target/browser-artifacts
mkdir -p "${artifacts}"
# The native side of the step-time comparison, measured now on the same machine.
cargo run --release --quiet -p dcbf-web --example step_time >"${artifacts}/native-step-time.json"
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
scripts/serve.sh --no-build "${port}" >"${artifacts}/server.log" 2>&1 &
server=$!
trap 'kill "${server}" 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  if (exec 3<>"/dev/tcp/127.0.0.1/${port}") 2>/dev/null; then break; fi
  sleep 0.1
done
DCBF_URL="http://127.0.0.1:${port}/" DCBF_ARTIFACTS="${artifacts}" \
  DCBF_NATIVE="${artifacts}/native-step-time.json" \
  node --test tests/browser/demo.test.mjs
kill "${server}" 2>/dev/null || true
trap - EXIT
echo "browser artifacts (screenshots, results.json): ${artifacts}/"

step "all tests passed"
