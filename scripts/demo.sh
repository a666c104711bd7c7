#!/usr/bin/env bash
# README command 1: install, build the CLI (only: not the test suite), and run the whole pipeline
# on the built-in demo volume.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/build.sh" matryoshka
"${MATRYOSHKA_BUILD_DIR:-$root/build}/matryoshka" demo --output "$root/out/demo" "$@"
