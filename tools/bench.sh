#!/usr/bin/env bash
# Builds and runs every benchmark; figures go to stdout (and bench-out/ for the record).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
bash "$here/tools/setup.sh"
mkdir -p "$here/bench-out"
"$here/build/bench/bench_seed_table" "$@" | tee "$here/bench-out/seed_table.txt"
