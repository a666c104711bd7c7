#!/usr/bin/env bash
# README command 2: install, build, and run the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/build.sh"
ctest --test-dir "${MATRYOSHKA_BUILD_DIR:-$root/build}" --output-on-failure -j 2 "$@"
