#!/usr/bin/env bash
# The unit and end-to-end tests again, built with AddressSanitizer and UndefinedBehaviorSanitizer
# (g++, build-asan/): any invalid memory access, leak, signed overflow or other undefined
# behaviour fails the run. CI runs it after tools/test.sh.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
bash deploy/install-deps.sh >/dev/null
if [ ! -f build-asan/CMakeCache.txt ]; then
  cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCALMON_SANITIZE=address,undefined \
    -DCALMON_BUILD_BENCH=OFF >/dev/null
fi
cmake --build build-asan -j"$(nproc)"
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1:detect_stack_use_after_return=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
export LSAN_OPTIONS=suppressions=$here/tools/lsan.supp
cd build-asan
ctest --output-on-failure -j"$(nproc)" --timeout 900
