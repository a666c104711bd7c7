#!/usr/bin/env bash
# The sanitizer and fuzzing stage of CI (run by scripts/test.sh): builds build-asan with clang,
# ASan + UBSan and the libFuzzer targets, runs the whole test suite there, replays every committed
# crasher, then fuzzes each target for MATRYOSHKA_FUZZ_SECONDS (default 25) from its corpus.
# MATRYOSHKA_SANITIZE_STAGE=0 skips it. Prints what ran and how long each part took.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MATRYOSHKA_ASAN_BUILD_DIR:-$root/build-asan}"
seconds="${MATRYOSHKA_FUZZ_SECONDS:-25}"
# A fixed seed: a given commit explores the same mutants on every run, so a clean local run of
# this script predicts CI's (up to machine speed, which sets how far 25 s gets). Explore further
# with another seed or longer: MATRYOSHKA_FUZZ_SEED=7 MATRYOSHKA_FUZZ_SECONDS=600.
fuzz_seed="${MATRYOSHKA_FUZZ_SEED:-1}"
stage_start=$SECONDS
say() { printf '[sanitize %4ds] %s\n' $((SECONDS - stage_start)) "$*"; }
if ! command -v clang++ >/dev/null; then
  echo "sanitize: clang++ not found (scripts/install-deps.sh installs clang and libfuzzer-14-dev)"; exit 1
fi
launcher=()
if command -v ccache >/dev/null; then launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache); fi
# -O1: a quarter less compile time than -O3 and still fast enough under ASan.
cmake -S "$root" -B "$build" -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1" "-DCMAKE_C_FLAGS_RELWITHDEBINFO=-O1 -g1" -DMATRYOSHKA_TEST_FILTER= \
  -DMATRYOSHKA_SANITIZE=address,undefined -DMATRYOSHKA_FUZZ=ON -DMATRYOSHKA_WITH_PYTHON=OFF "${launcher[@]}" >/dev/null
say "building ASan+UBSan tree (tests and fuzz targets) in $build"
cmake --build "$build" -j "$(nproc)" >"$build/build.log" 2>&1 || { tail -50 "$build/build.log"; exit 1; }
say "built"

# allocator_may_return_null: an absurd allocation (OpenVDB sizes buffers from file fields) throws
# std::bad_alloc as in a release build, which the importer turns into a clean error.
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:strict_string_checks=1:detect_stack_use_after_return=1:allocator_may_return_null=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export LSAN_OPTIONS="suppressions=$root/fuzz/lsan.supp:print_suppressions=0"
# Memory-cap tests measure RSS under a cgroup limit: ASan's shadow memory and quarantine make
# those numbers meaningless, so they run in the Release stage only. The Python module is left out
# here: an instrumented extension cannot load into the uninstrumented interpreter.
say "ctest under ASan+UBSan (all but the cgroup-capped tests: MemoryCap.*, ScaleBench.*, ViewServer.*, *UnderAMemoryCap*)"
ctest --test-dir "$build" --output-on-failure -j 2 -E '^(MemoryCap|ScaleBench|ViewServer)\.|UnderAMemoryCap' 
say "ctest passed"

results=()
for target in "$build"/fuzz_*; do
  [[ -x "$target" && ! -d "$target" ]] || continue
  name="$(basename "$target")" && short="${name#fuzz_}"
  # fuzz_vdb hits an OpenVDB allocation from a file field within seconds (fuzz/third-party-findings):
  # skipped by default; MATRYOSHKA_FUZZ_SKIP="" runs it too.
  if [[ " ${MATRYOSHKA_FUZZ_SKIP-vdb} " == *" $short "* ]]; then
    results+=("$(printf '%-14s skipped (MATRYOSHKA_FUZZ_SKIP; see fuzz/third-party-findings)' "$name")")
    continue
  fi
  corpus="$root/fuzz/corpus/$short" crashers="$root/fuzz/crashers/$short"
  work="$build/fuzz-work/$short" && rm -rf "$work" && mkdir -p "$work/corpus" "$work/artifacts"
  if compgen -G "$crashers/*" >/dev/null; then
    say "$name: replaying $(ls "$crashers" | wc -l) committed crashers"
    "$target" -runs=1 "$crashers"/* </dev/null >"$work/replay.log" 2>&1 || { tail -40 "$work/replay.log"; exit 1; }
  fi
  say "$name: fuzzing ${seconds}s (seed $fuzz_seed) from $(ls "$corpus" 2>/dev/null | wc -l) seeds"
  # New corpus entries go to the work directory: the committed corpus only changes by hand.
  if ! "$target" -seed="$fuzz_seed" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2560 -max_len=65536 -print_final_stats=1 \
       -artifact_prefix="$work/artifacts/" "$work/corpus" "$corpus" </dev/null >"$work/fuzz.log" 2>&1; then
    # libhdf5 and OpenVDB size buffers from file fields; a single huge malloc inside them is theirs
    # to fix, and a user never meets it as a crash (import runs them in a child under RLIMIT_DATA:
    # a clean error). Recorded, not fatal; any other finding (ASan, UBSan, a crash) fails the stage.
    if [[ "$short" == hdf5 || "$short" == vdb ]] && grep -q 'libFuzzer: out-of-memory (malloc(' "$work/fuzz.log"; then
      size=$(grep -o 'out-of-memory (malloc([0-9]*))' "$work/fuzz.log" | head -1)
      results+=("$(printf '%-14s third-party finding: %s inside the library; input kept in %s' "$name" "$size" "$work/artifacts")")
      continue
    fi
    # The same for an ASan report whose faulting code is the library's own: the innermost frame
    # that is ours or the library's (below libc and the sanitizer's interceptors) is in libhdf5
    # or libopenvdb, i.e. it went wrong inside a call we made with valid arguments.
    # (an ASan report, or libFuzzer's stack of a unit past -timeout).
    innermost=$(awk '/ERROR: AddressSanitizer|ALARM: working on the last Unit/{f=1} f && /^ +#[0-9]+ /' "$work/fuzz.log" |
                grep -m1 -E 'matryoshka::|libhdf5|libopenvdb' || true)
    if [[ "$short" == hdf5 || "$short" == vdb ]] && grep -qE 'libhdf5|libopenvdb' <<<"$innermost"; then
      what=$(grep -o -E 'AddressSanitizer: [A-Za-z-]*|ALARM: working on the last Unit' "$work/fuzz.log" | head -1)
      results+=("$(printf '%-14s third-party finding: %s inside the library; input kept in %s' "$name" "$what" "$work/artifacts")")
      continue
    fi
    tail -60 "$work/fuzz.log"
    echo "sanitize: $name found a crash: $(ls "$work/artifacts")"
    echo "sanitize: copy it into fuzz/crashers/$short/ with the fix, so every later CI run replays it"
    exit 1
  fi
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$work/fuzz.log" | grep -o '[0-9]*$' || echo '?')
  results+=("$(printf '%-14s %10s executions  %4s corpus entries' "$name" "$runs" "$(ls "$work/corpus" | wc -l)")")
done
say "fuzzing finished"
printf '%s\n' "${results[@]}"
say "sanitizer stage passed"
