#!/usr/bin/env bash
# README command 2: set up, build and pass the tests.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
bash "$here/tools/setup.sh"
cd "$here/build"
ctest --output-on-failure -j"$(nproc)" --timeout 600
