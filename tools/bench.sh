#!/usr/bin/env bash
# Builds and runs every benchmark; figures go to stdout and to bench-out/. `--quick` for a short run.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
bash "$here/tools/setup.sh"
mkdir -p "$here/bench-out"
quick=()
[ "${1:-}" = "--quick" ] && quick=(--quick)
"$here/build/bench/bench_seed_table" "${quick[@]}" | tee "$here/bench-out/seed_table.txt"
"$here/build/bench/bench_multibeam" "${quick[@]}" | tee "$here/bench-out/multibeam.txt"
"$here/build/bench/bench_monitor" "${quick[@]}" | tee "$here/bench-out/monitor.txt"
"$here/build/bench/bench_sea" "${quick[@]}" | tee "$here/bench-out/sea.txt"
"$here/build/bench/bench_readers" "${quick[@]}" --dir "$here/build/bench-readers-tmp" | tee "$here/bench-out/readers.txt"
"$here/build/bench/bench_dds" "$here/build" | grep -v '^20[0-9][0-9]-' | tee "$here/bench-out/dds.txt"
# The batch against Ceres Solver, when libceres-dev is installed (bench_ceres is built then).
if [ -x "$here/build/bench/bench_ceres" ]; then
  lengths=(12 60 200)
  [ ${#quick[@]} -gt 0 ] && lengths=(12 60)
  "$here/build/bench/bench_ceres" "${lengths[@]}" | tee "$here/bench-out/ceres.txt"
fi
# Batch time and memory against sortie length (the 1 h and 5 h lengths take 40 minutes and 10 GB
# of disk with their simulation: `bench/batch_scale.sh build --data DIR 60 600 3600 18000`).
bash "$here/bench/batch_scale.sh" "$here/build" 60 600 | tee "$here/bench-out/batch_scale.txt"
