#!/usr/bin/env bash
# Builds the libFuzzer harnesses (clang, ASan+UBSan) in build-fuzz/ (or $CALMON_FUZZ_BUILD) and runs each for a bounded
# time from the seed corpus in fuzz/corpus/ (copied: the repository's corpus is not modified).
#   tools/fuzz.sh [SECONDS_EACH] [HARNESS...]     (default 30 s each, all harnesses)
# CI runs it for a short time; run it for hours before a release. Harnesses run one per core. A crash leaves its input in
# <build>/findings/ and the script fails. Prints executions per harness.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
seconds=${1:-30}
shift || true
harnesses=("$@")
[ ${#harnesses[@]} -gt 0 ] || harnesses=(config ins_csv returns_csv pings_csv caris_svp sbet las samples history)
cd "$here"
b=${CALMON_FUZZ_BUILD:-build-fuzz}
if [ ! -f "$b/CMakeCache.txt" ]; then
  cmake -S . -B "$b" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++-14 \
    -DCMAKE_C_COMPILER=clang-14 -DCALMON_FUZZ=ON -DBUILD_TESTING=OFF -DCALMON_BUILD_BENCH=OFF >/dev/null
fi
targets=()
for h in "${harnesses[@]}"; do targets+=("fuzz_$h"); done
cmake --build "$b" -j"$(nproc)" --target "${targets[@]}"
mkdir -p "$b"/findings
printf '\n| harness | seconds | executions | per second | corpus | result |\n| --- | --- | --- | --- | --- | --- |\n' >"$b"/summary.md
# One harness per core at a time (each is one process on one thread), each for its full time.
run_one() {
  local h=$1 work="$b"/corpus-work/$1 log="$b"/fuzz_$1.log
  mkdir -p "$work"
  cp -n fuzz/corpus/"$h"/* "$work"/ 2>/dev/null || true
  if ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 \
    "$b/fuzz/fuzz_$h" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="$b"/findings/"$h"- "$work" >"$log" 2>&1; then
    echo clean >"$b/fuzz_$h.result"
  else
    echo "FOUND (see $log and $b/findings/)" >"$b/fuzz_$h.result"
  fi
}
jobs_at_once=$(nproc)
running=0
for h in "${harnesses[@]}"; do
  run_one "$h" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs_at_once" ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait || true
status=0
for h in "${harnesses[@]}"; do
  log="$b"/fuzz_$h.log
  work="$b"/corpus-work/$h
  result=$(cat "$b/fuzz_$h.result" 2>/dev/null || echo "FOUND (no result: see $log)")
  [ "$result" = clean ] || status=1
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  files=$(find "$work" -type f | wc -l)
  printf '| %s | %s | %s | %s | %s | %s |\n' "$h" "$seconds" "${execs:-?}" "$(( ${execs:-0} / seconds ))" "$files" "$result" \
    >>"$b"/summary.md
done
echo "fuzzing on $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores:"
cat "$b"/summary.md
exit $status
