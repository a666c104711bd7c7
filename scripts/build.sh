#!/usr/bin/env bash
# Installs missing packages, then configures and builds Matryoshka (Release) into build/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
build="${MATRYOSHKA_BUILD_DIR:-$root/build}"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release -DMATRYOSHKA_TEST_FILTER= >/dev/null
cmake --build "$build" -j "$(nproc)"
