#!/usr/bin/env bash
# Idempotent set-up of everything the tests need beyond the Rust toolchain:
#  - the wasm32-unknown-unknown target,
#  - wasm-bindgen-cli at exactly the version of the wasm-bindgen crate in Cargo.lock,
#  - binaryen's wasm-opt from npm (scripts/tools/), when npm is there,
#  - Debian's chromium and the browser test's npm packages (tests/browser/),
#  - the Python tests' virtual environment (python/requirements-test.txt: maturin, pytest, numpy,
#    torch, qpth), once, under ~/.cache/dcbf/ (or $DCBF_CACHE), keyed by the requirements' hash;
#    it prints the environment's path last (scripts/python-env.sh reads it the same way).
# Safe to run again: each step checks first and does nothing when already done.
#
#   --page   only what building the page needs (the wasm target, wasm-bindgen-cli, wasm-opt), as
#            scripts/serve.sh asks for it
set -euo pipefail
cd "$(dirname "$0")/.."

page_only=0
for arg in "$@"; do
  case "${arg}" in
    --page) page_only=1 ;;
    *)
      echo "setup: unknown argument '${arg}' (expected --page or nothing)" >&2
      exit 2
      ;;
  esac
done

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  echo "setup: adding the wasm32-unknown-unknown target"
  rustup target add wasm32-unknown-unknown
fi

if [ "${page_only}" = 0 ]; then
for component in rustfmt clippy; do
  if ! rustup component list --installed | grep -q "^${component}"; then
    echo "setup: adding ${component}"
    rustup component add "${component}"
  fi
done
fi

# The version the workspace locks (the CLI must match the crate exactly).
if [ ! -f Cargo.lock ]; then
  cargo generate-lockfile
fi
want=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/version = |"/, ""); print; exit }' Cargo.lock)
if [ -z "${want}" ]; then
  echo "setup: could not read the wasm-bindgen version from Cargo.lock" >&2
  exit 1
fi
have=$(wasm-bindgen --version 2>/dev/null | awk '{ print $2 }' || true)
if [ "${have}" != "${want}" ]; then
  echo "setup: installing wasm-bindgen-cli ${want} (found '${have:-none}'); this takes a few minutes"
  # --locked can fail when the registry lacks the newest lock-file versions; the version pin is
  # what matters here.
  cargo install wasm-bindgen-cli --version "${want}" --force
fi
# binaryen's wasm-opt (pinned in scripts/tools/package-lock.json), which shrinks the page's
# bundle; installed again only when the lock file changed (a copy is its stamp). Without npm the
# page still builds, unoptimised (scripts/serve.sh says so).
tools_stamp=scripts/tools/node_modules/.dcbf-package-lock.json
if command -v npm >/dev/null 2>&1; then
  if ! cmp -s scripts/tools/package-lock.json "${tools_stamp}" 2>/dev/null; then
    echo "setup: installing wasm-opt (binaryen, npm ci in scripts/tools)"
    (cd scripts/tools && npm ci --no-audit --no-fund --loglevel=error)
    cp scripts/tools/package-lock.json "${tools_stamp}"
  fi
else
  echo "setup: npm not found: the page's bundle will not be optimised with wasm-opt"
fi
if [ "${page_only}" = 1 ]; then
  echo "setup: ok for the page (wasm32 target, wasm-bindgen ${want})"
  exit 0
fi
if ! command -v node >/dev/null 2>&1; then
  echo "setup: Node.js is required for the wasm tests (apt-get install nodejs)" >&2
  exit 1
fi

# The browser test: Debian's Chromium (Playwright cannot download a browser here) and the
# pinned playwright-core from tests/browser/package-lock.json.
if [ ! -x /usr/bin/chromium ]; then
  echo "setup: installing Debian's chromium for the browser test"
  if [ "$(id -u)" = 0 ]; then sudo=""; else sudo="sudo"; fi
  ${sudo} apt-get update -qq
  DEBIAN_FRONTEND=noninteractive ${sudo} apt-get install -y -qq chromium >/dev/null
fi
# npm ci runs again only when the lock file changed since it last did (a copy is its stamp).
stamp=tests/browser/node_modules/.dcbf-package-lock.json
if ! cmp -s tests/browser/package-lock.json "${stamp}" 2>/dev/null; then
  echo "setup: installing the browser test's npm packages (npm ci)"
  (cd tests/browser && npm ci --no-audit --no-fund --loglevel=error)
  cp tests/browser/package-lock.json "${stamp}"
fi
# The Python tests' environment, outside the clone so that a fresh clone reuses it. torch from
# PyPI is about 6 GB installed (the CUDA build; it runs on the CPU): the first run downloads it.
venv=$(scripts/python-env.sh)
if [ ! -f "${venv}/.dcbf-ready" ]; then
  echo "setup: creating the Python test environment ${venv} (torch is large: a few minutes once)"
  rm -rf "${venv}"
  python3 -m venv "${venv}"
  "${venv}/bin/pip" install --quiet --disable-pip-version-check -r python/requirements-test.txt
  touch "${venv}/.dcbf-ready"
fi
echo "setup: ok (wasm-bindgen ${want}, $(node --version), $(/usr/bin/chromium --version 2>/dev/null | head -n 1), Python env ${venv})"
