#!/usr/bin/env bash
# README command 1: set up, build and run the main job on its embedded default.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
bash "$here/tools/setup.sh"
out=${CALMON_DEMO_DIR:-$here/demo-out}
calmon="$here/build/tools/calmon"
echo
echo "== The seed paper's first trial: two opposite lines, boresight misaligned 10/15/20 degrees"
"$calmon" simulate --scenario seed-two-lines --out "$out/seed-two-lines"
"$calmon" calibrate --config "$out/seed-two-lines/calmon.toml" --ins "$out/seed-two-lines/ins.csv" \
  --returns "$out/seed-two-lines/returns.csv"
