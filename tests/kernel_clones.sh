#!/usr/bin/env bash
# The per-return kernels are compiled three times (estimator/src/dispatch.hpp) and the loader
# runs the clone of the CPU it finds, so the native tests exercise one clone only: on the
# project's AVX-512 machine, x86-64-v4. This runs the tests that hold the kernels to their plain
# references (and the fast paths to the plain ones) on a CPU emulated by QEMU's user mode: with
# `-cpu max,-avx512f` (AVX2 and FMA, no AVX-512) the x86-64-v3 clone, with `-cpu qemu64` the
# generic one. Each run first checks that it reached the clone it names (KernelClone test).
# About 18 times slower than native: 25-36 s a clone on 2 cores.
#   tests/kernel_clones.sh BUILD_DIR QEMU_CPU EXPECTED_CLONE
set -euo pipefail
build=$1 cpu=$2 expect=$3
if ! command -v qemu-x86_64 > /dev/null; then
  echo "kernel_clones.sh: qemu-x86_64 not found; deploy/install-deps.sh installs it (Debian's qemu-user)" >&2
  exit 1
fi
export CALMON_EXPECT_CLONE=$expect
run() {
  local binary=$1 filter=$2
  echo "== $binary on qemu -cpu $cpu (the $expect clone): $filter"
  qemu-x86_64 -cpu "$cpu" "$build/tests/$binary" --gtest_filter="$filter" --gtest_brief=1
}
# The kernels' own tests: window_row, window_rows4 and the batch's linearisations against the
# plain condition(); the scan trigonometry taken on either thread; the clone reached.
run test_jacobians '*'
# The rank updates against Eigen's selfadjoint update, the kernel sums against their pair-by-pair
# references, and the window against the batch adjustment on the same returns.
run test_window 'BlockStatistics.*:WindowedEstimator.EqualsTheBatchAdjustmentOnTheSameReturns'
# The streamed batch against the in-memory one to the bit, and the honest covariance's interval
# sums (the 4-lane kernel) against the return-by-return sums.
run test_adjustment 'StreamingBatch.*:Adjustment.IntervalSumsEqualTheReturnByReturnSums'
