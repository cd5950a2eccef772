#!/usr/bin/env bash
# The estimator's threaded tests under ThreadSanitizer (g++, build-tsan/): the two-thread monitor
# (its window's thread, and the aligner waiting for it at each block when the latency is
# estimated), the aligner's latency schedule, the streamed batch's reader and preparing
# threads, and the monitor's batch array read on another thread. Any data race fails the run.
# Not part of CI (a third build, about ten minutes here); run it after changing a thread's
# hand-over.
#   tools/test-tsan.sh
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
bash deploy/install-deps.sh >/dev/null
if [ ! -f build-tsan/CMakeCache.txt ]; then
  cmake -S . -B build-tsan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCALMON_SANITIZE=thread -DCALMON_BUILD_BENCH=OFF >/dev/null
fi
cmake --build build-tsan -j"$(nproc)" --target test_drift test_stream test_adjustment
export TSAN_OPTIONS=halt_on_error=1:second_deadlock_stack=1
build-tsan/tests/test_drift --gtest_filter='MonitorScenario.*'
build-tsan/tests/test_stream
build-tsan/tests/test_adjustment --gtest_filter='StreamingBatch.*:StreamedArray.*'
