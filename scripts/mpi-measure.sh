#!/usr/bin/env bash
# Reruns the measurements of docs/distributed.md: the k-d split balanced on cells, on active
# cells and on brick-table ranges, on aneurism (shared data) and on the off-centre volume
# (scripts/mpi-offcentre-volume.py), then the memory check (every rank capped at M/N) on a
# 768^3 Marschner-Lobb volume. Everything is written under WORK (default /tmp/matryoshka-mpi-measure):
# about 2.5 GB of files, about 15 minutes on a 2-core machine.
#
#   bash scripts/mpi-measure.sh [WORK] [balance|memory|all]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MATRYOSHKA_BUILD_DIR:-$root/build}"
work="${1:-/tmp/matryoshka-mpi-measure}"
what="${2:-all}"
mkdir -p "$work"
M="$build/matryoshka"
MPI="$build/matryoshka-mpi"
for tool in "$M" "$MPI"; do
  [[ -x "$tool" ]] || { echo "mpi-measure: $tool is not built (cmake --build build)" >&2; exit 1; }
done

if [[ "$what" == all || "$what" == balance ]]; then
  aneurism="$root/../shared/data/aneurism/aneurism.nhdr"
  if [[ -f "$aneurism" ]]; then
    [[ -f "$work/an.vol" ]] || "$M" import "$aneurism" -o "$work/an.vol"
    "$MPI" bench "$work/an.vol" --iso 56 --ranks 1,2,4,7,8 --balance cells,active,ranges --size 512 --orbit 6 --threads 1 \
      --work "$work/an-bench" --json "$work/an-bench.json"
  else
    echo "mpi-measure: $aneurism not found: aneurism left out" >&2
  fi
  # The module needs numpy: Debian's python3 has it (python3-numpy).
  [[ -f "$work/off.vol" ]] || PYTHONPATH="$build/python" /usr/bin/python3 "$root/scripts/mpi-offcentre-volume.py" "$work/off.vol" 256
  "$MPI" bench "$work/off.vol" --iso 128 --ranks 1,2,4,7,8 --balance cells,active,ranges --size 512 --orbit 6 --threads 1 \
    --work "$work/off-bench" --json "$work/off-bench.json"
  # The same field in 16^3 bricks: a finer grid for the planes.
  [[ -f "$work/off16.vol" ]] || PYTHONPATH="$build/python" /usr/bin/python3 "$root/scripts/mpi-offcentre-volume.py" "$work/off16.vol" 256 16
  "$MPI" bench "$work/off16.vol" --iso 128 --ranks 1,2,4,7,8 --balance cells,active,ranges --size 512 --orbit 6 --threads 1 \
    --work "$work/off16-bench" --json "$work/off16-bench.json"
fi

if [[ "$what" == all || "$what" == memory ]]; then
  [[ -f "$work/ml768.vol" ]] || "$M" generate marschner-lobb --dims 768 768 768 -o "$work/ml768.vol"
  "$MPI" bench "$work/ml768.vol" --memory-check --iso 128 --ranks 2,4,8 --size 256 --orbit 2 --threads 1 \
    --work "$work/ml768-memory" --json "$work/ml768-memory.json"
fi
