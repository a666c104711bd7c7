#!/usr/bin/env bash
# README command 2: install, build (Release), run the whole test suite (ctest), then the
# sanitizer stage (scripts/sanitize.sh: the suite again under ASan+UBSan, and every fuzz target).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
start=$SECONDS
bash "$root/scripts/build.sh"
echo "[test] Release build: $((SECONDS - start)) s"
ctest --test-dir "${MATRYOSHKA_BUILD_DIR:-$root/build}" --output-on-failure -j 2 "$@"
echo "[test] Release build + ctest: $((SECONDS - start)) s"
if [[ "${MATRYOSHKA_SANITIZE_STAGE:-1}" != 0 ]]; then
  bash "$root/scripts/sanitize.sh"
else
  echo "[test] sanitizer stage skipped (MATRYOSHKA_SANITIZE_STAGE=0)"
fi
echo "[test] total: $((SECONDS - start)) s"
