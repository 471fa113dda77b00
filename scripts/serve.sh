#!/usr/bin/env bash
# Builds the live demo and serves it on localhost: scripts/serve.sh [PORT]  (default 8000)
#
#   --build-only   build www/pkg/ and stop (what scripts/test.sh does before the browser test)
#   --no-build     serve what www/pkg/ already holds
#
# The build: what it needs installed first (scripts/setup.sh --page: the wasm target,
# wasm-bindgen-cli and, with npm, binaryen's wasm-opt, once), dcbf-web in release for wasm32, then
# `wasm-bindgen --target web` into www/pkg/ (generated, not committed; with dcbf_web.d.ts, the
# bindings' TypeScript types), then `wasm-opt -O3` when it shrinks the bundle. The
# server is Python's http.server; it also sends the cross-origin-isolation headers, which give
# the page's step-time plot a 5 µs timer instead of 100 µs. Any other static server works too.
set -euo pipefail
cd "$(dirname "$0")/.."

build=1
serve=1
port=8000
for arg in "$@"; do
  case "${arg}" in
    --build-only) serve=0 ;;
    --no-build) build=0 ;;
    -h | --help)
      sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
      exit 0
      ;;
    *)
      if [[ "${arg}" =~ ^[0-9]+$ ]] && [ "${arg}" -ge 1 ] && [ "${arg}" -le 65535 ]; then
        port="${arg}"
      else
        echo "serve: bad argument '${arg}' (expected a port in 1..65535, --build-only or --no-build)" >&2
        exit 2
      fi
      ;;
  esac
done

if [ "${build}" = 1 ]; then
  # The wasm target and wasm-bindgen-cli at the locked version, installed once (idempotent);
  # not the browser test's set-up.
  scripts/setup.sh --page
  cargo build --release --target wasm32-unknown-unknown -p dcbf-web
  rm -rf www/pkg
  wasm-bindgen --target web --remove-name-section --out-dir www/pkg \
    target/wasm32-unknown-unknown/release/dcbf_web.wasm
  wasm=www/pkg/dcbf_web_bg.wasm
  sizes() { echo "$(wc -c <"$1") bytes, $(gzip -9 -c "$1" | wc -c) gzipped"; }
  before=$(sizes "${wasm}")
  # wasm-opt -O3 with the features rustc's output uses, kept only when it is smaller.
  opt=scripts/tools/node_modules/.bin/wasm-opt
  if [ -x "${opt}" ]; then
    if "${opt}" -O3 --enable-simd --enable-bulk-memory --enable-nontrapping-float-to-int \
      --enable-sign-ext --enable-mutable-globals --enable-reference-types --enable-multivalue \
      "${wasm}" -o "${wasm}.opt"; then
      if [ "$(wc -c <"${wasm}.opt")" -lt "$(wc -c <"${wasm}")" ]; then
        mv "${wasm}.opt" "${wasm}"
        echo "serve: wasm-opt -O3: ${before} -> $(sizes "${wasm}")"
      else
        rm -f "${wasm}.opt"
        echo "serve: wasm-opt did not shrink the bundle; kept as built"
      fi
    else
      rm -f "${wasm}.opt"
      echo "serve: WARNING: wasm-opt failed; the bundle is kept as built (unoptimised)" >&2
    fi
  else
    echo "serve: wasm-opt is not installed (scripts/setup.sh --page needs npm); the bundle is not optimised"
  fi
  echo "serve: built www/pkg/ (dcbf_web_bg.wasm: $(sizes "${wasm}"))"
fi

if [ "${serve}" = 1 ]; then
  if [ ! -f www/pkg/dcbf_web.js ]; then
    echo "serve: www/pkg/ is empty; run without --no-build first" >&2
    exit 1
  fi
  echo "serve: http://127.0.0.1:${port}/ (Ctrl-C stops)"
  exec python3 - "${port}" www <<'PY'
import functools
import http.server
import sys


class Handler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {
        **http.server.SimpleHTTPRequestHandler.extensions_map,
        ".wasm": "application/wasm",
        ".js": "text/javascript",
        ".json": "application/json",
        ".safetensors": "application/octet-stream",
    }

    def end_headers(self):
        self.send_header("Cross-Origin-Opener-Policy", "same-origin")
        self.send_header("Cross-Origin-Embedder-Policy", "require-corp")
        self.send_header("Cache-Control", "no-cache")
        super().end_headers()

    def log_message(self, format, *args):
        pass


port, root = int(sys.argv[1]), sys.argv[2]
server = http.server.ThreadingHTTPServer(
    ("127.0.0.1", port), functools.partial(Handler, directory=root)
)
try:
    server.serve_forever()
except KeyboardInterrupt:
    pass
PY
fi
