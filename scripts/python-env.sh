#!/usr/bin/env bash
# Prints the path of the Python tests' virtual environment: under ${DCBF_CACHE:-~/.cache/dcbf},
# named by the hash of python/requirements-test.txt (a changed pin gets a new environment).
# scripts/setup.sh creates it; scripts/test.sh uses it.
set -euo pipefail
cd "$(dirname "$0")/.."
key=$(sha256sum python/requirements-test.txt | cut -c1-12)
echo "${DCBF_CACHE:-${HOME}/.cache/dcbf}/python-${key}"
