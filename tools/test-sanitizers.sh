#!/usr/bin/env bash
# The unit and end-to-end tests again, built with AddressSanitizer and UndefinedBehaviorSanitizer
# (clang, build-asan/; clang because g++'s UBSan takes an hour on Eigen here), then each libFuzzer
# harness for a short bounded time from the same build: any invalid memory access, leak, signed
# overflow or other undefined behaviour fails the run. CI runs it after tools/test.sh.
#   tools/test-sanitizers.sh [FUZZ_SECONDS_EACH]     (default 15)
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
bash deploy/install-deps.sh >/dev/null
if [ ! -f build-asan/CMakeCache.txt ]; then
  cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_C_COMPILER=clang-14 \
    -DCALMON_FUZZ=ON -DCALMON_BUILD_BENCH=OFF >/dev/null
fi
cmake --build build-asan -j"$(nproc)"
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
export LSAN_OPTIONS=suppressions=$here/tools/lsan.supp
# The window's honesty Monte Carlo checks (80 seeds at 1 kHz, 32 at 10 kHz, 80 seed pairs for the slow
# INS error's share) take minutes under ASan and run no code the other
# window tests do not; so does assess's eight-sortie comparison (5.5 minutes; the same
# assess_trajectory, realizations on two threads and Monitor run under ASan in cli_roundtrip's
# `calmon assess`); so do the history's sixteen-sortie campaign (the monitor and the history
# store run under ASan in the other history tests and e2e_daemon) and the batch adjustment's 200-
# and 40-seed lidar and 100-seed multibeam Monte Carlo checks of its sigma (4.5 minutes there;
# adjust() and its honest sigma, for both sensors, run under ASan in the other adjustment tests and
# cli_roundtrip's `calmon calibrate`). The streamed batch's bit-identity over four adjustments and
# the two-thread monitor's over three sorties (43 s each under ASan) also run there only: the
# streaming preparation, its threads and the scratch copy run under ASan in
# StreamingBatch.PreparesTheSameObservations, the Replay stream tests and cli_roundtrip, and the
# monitor's worker thread in every calmond of the end-to-end tests (estimator_threads = 2).
# The comparison of the batch's passes made together with the same passes made apart (sixteen
# adjustments, 41 s under ASan) likewise: passes made together are the default, so every other
# adjustment test runs them under ASan.
# tools/test.sh runs them all in the optimised build.
(cd build-asan && ctest --output-on-failure -j"$(nproc)" --timeout 900 \
  -E 'ReportedSigmaMatchesTheSpreadUnderCorrelatedErrors|ReportedSigmaMatchesTheSpreadAtTenKilohertz|ConsiderCovarianceIsTheSlowInsErrorsEffect|PredictsTheMonitorsSigmaWithinTwentyPercent|ACreepIsFlaggedBeforeAnySortieAlerts|MonteCarloSpreadMatchesReportedSigma|HonestSigmaMatchesTheSpreadUnderSharedAndSlowInsErrors|MultibeamSeedRecoversTheMisalignmentWithAnHonestSigma|EqualsTheInMemoryAdjustmentBitForBit|TwoThreadsGiveTheOneThreadUpdates|FusedPassesAgreeWithSeparatePasses')
CALMON_FUZZ_BUILD=build-asan bash tools/fuzz.sh "${1:-15}"
