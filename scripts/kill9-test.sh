#!/usr/bin/env bash
# kill -9 at random moments during generate / import (raw, VDB) / preprocess (every variant) /
# render --depth. After every kill each target must be the old complete file or the new complete
# file (SHA-256 against a clean run), and after the next successful run the directory must hold
# exactly what a clean run leaves (same names, same du -sb). Usage: kill9-test.sh [ROUNDS] [CLI]
# MATRYOSHKA_KILL9_EDGE sets the big volume's edge (default 256; ctest uses 128).
set -euo pipefail
rounds="${1:-50}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cli="${2:-${MATRYOSHKA_BUILD_DIR:-$root/build}/matryoshka}"
data="${MATRYOSHKA_DATA:-$root/../shared/data}"
n="${MATRYOSHKA_KILL9_EDGE:-256}"
scratch="$(mktemp -d "${TMPDIR:-/tmp}/matryoshka-kill9.XXXXXX")"
trap 'rm -rf "$scratch"' EXIT
cd "$scratch"

# Inputs: a big volume (runs long enough to be killed mid-write) and a small one (the "old" file).
"$cli" generate noise --dims $n $n $n -o $scratch/big.vol >/dev/null 2>&1
"$cli" generate sphere --dims 48 48 48 -o $scratch/small.vol >/dev/null 2>&1
head -c $((n * n * n)) /dev/urandom > big.raw
head -c $((48 * 48 * 48)) /dev/urandom > small.raw
"$cli" preprocess $scratch/big.vol -o $scratch/big.tree --tree compact >/dev/null 2>&1
"$cli" preprocess $scratch/small.vol -o $scratch/small.tree --tree compact >/dev/null 2>&1
vdb="$data/vdb_smoke/smoke.vdb"
vdb_old="$data/vdb_sphere/sphere.vdb"

# Each command: NAME, then a template with IN (input), OUT (output stem) replaced.
commands=(
  "generate|generate noise --dims $n $n $n -o OUT.vol|generate sphere --dims 48 48 48 -o OUT.vol|OUT.vol"
  "import-raw|import $scratch/big.raw --format raw --dims $n $n $n --type u8 -o OUT.vol|import $scratch/small.raw --format raw --dims 48 48 48 --type u8 -o OUT.vol|OUT.vol"
  "preprocess-normal|preprocess $scratch/big.vol -o OUT.tree --tree normal|preprocess $scratch/small.vol -o OUT.tree --tree normal|OUT.tree"
  "preprocess-grouped|preprocess $scratch/big.vol -o OUT.tree --tree grouped|preprocess $scratch/small.vol -o OUT.tree --tree grouped|OUT.tree"
  "preprocess-ordered|preprocess $scratch/big.vol -o OUT.tree --tree ordered|preprocess $scratch/small.vol -o OUT.tree --tree ordered|OUT.tree"
  "preprocess-compact|preprocess $scratch/big.vol -o OUT.tree --tree compact|preprocess $scratch/small.vol -o OUT.tree --tree compact|OUT.tree"
  "render-depth|render $scratch/big.vol --tree $scratch/big.tree --iso 128 --size 1024 -o OUT.png --depth OUT.pfm|render $scratch/small.vol --tree $scratch/small.tree --iso 100 --size 64 -o OUT.png --depth OUT.pfm|OUT.png OUT.pfm"
)
if [[ -f "$vdb" && -f "$vdb_old" ]]; then
  commands+=("import-vdb|import $vdb -o OUT.vol|import $vdb_old -o OUT.vol|OUT.vol")
else
  echo "kill9: shared VDB files absent, import-vdb skipped"
fi

hash_of() { [[ -f "$1" ]] && sha256sum "$1" | cut -d' ' -f1 || echo absent; }
now() { date +%s.%N; }
failures=0
printf '%-20s %7s %7s %9s %7s %7s %10s %10s %s\n' command rounds killed completed old new leftover after_next du_equal
for entry in "${commands[@]}"; do
  IFS='|' read -r name new_cmd old_cmd outputs <<<"$entry"
  rm -rf clean work && mkdir clean work
  # Reference: a clean run in its own directory (new), and the old files.
  start=$(now)
  (cd clean && $cli ${new_cmd//OUT/out} >/dev/null 2>"$scratch/err") || { cat "$scratch/err"; echo "kill9: $name: the clean run failed"; exit 1; }
  seconds=$(echo "$(now) - $start" | bc)
  mkdir old && (cd old && $cli ${old_cmd//OUT/out} >/dev/null 2>"$scratch/err") || { cat "$scratch/err"; echo "kill9: $name: the old run failed"; exit 1; }
  killed=0 completed=0 old_count=0 new_count=0 leftover=0
  for ((r = 0; r < rounds; ++r)); do
    for o in $outputs; do cp "old/${o//OUT/out}" "work/${o//OUT/out}"; done
    delay=$(echo "scale=4; $seconds * 1.1 * $RANDOM / 32767" | bc)
    (cd work && exec $cli ${new_cmd//OUT/out} >/dev/null 2>&1) &
    pid=$!
    sleep "$delay"
    if kill -9 "$pid" 2>/dev/null; then :; fi
    if wait "$pid" 2>/dev/null; then completed=$((completed + 1)); else killed=$((killed + 1)); fi
    for o in $outputs; do
      f="${o//OUT/out}"
      h=$(hash_of "work/$f")
      if [[ "$h" == "$(hash_of "old/$f")" ]]; then old_count=$((old_count + 1))
      elif [[ "$h" == "$(hash_of "clean/$f")" ]]; then new_count=$((new_count + 1))
      else echo "kill9: $name round $r: $f is neither the old nor the new complete file ($h)"; failures=$((failures + 1)); fi
    done
    # Anything else in the directory (a hidden temporary) is a leftover of this kill.
    extra=$(find work -mindepth 1 -name '.*' | wc -l)
    leftover=$((leftover + extra))
  done
  (cd work && $cli ${new_cmd//OUT/out} >/dev/null 2>&1) || { echo "kill9: $name: the run after the kills failed"; exit 1; }
  after=$(find work -mindepth 1 -name '.*' | wc -l)
  du_clean=$(du -sb clean | cut -f1) du_work=$(du -sb work | cut -f1)
  same_names=$([[ "$(ls -A clean)" == "$(ls -A work)" ]] && echo yes || echo no)
  du_equal=$([[ "$du_clean" == "$du_work" && "$same_names" == yes ]] && echo yes || echo "no ($du_clean vs $du_work)")
  [[ "$after" == 0 && "$du_equal" == yes ]] || failures=$((failures + 1))
  printf '%-20s %7d %7d %9d %7d %7d %10d %10d %s\n' "$name" "$rounds" "$killed" "$completed" "$old_count" "$new_count" "$leftover" "$after" "$du_equal"
  rm -rf old
done
echo "kill9: clean-run seconds are per command; leftover = hidden files right after the kills (swept by the next run), after_next must be 0"
[[ "$failures" == 0 ]] || { echo "kill9: $failures failures"; exit 1; }
echo "kill9: passed"
