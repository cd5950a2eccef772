#!/usr/bin/env bash
# Batch calibration time and peak memory against sortie length (issue 10, goal 3): a 10 kHz
# production line of each length is simulated, written as ins.csv and returns.csv, and calibrated
# by `calmon calibrate`, streamed (returns.csv parsed once into a binary scratch copy that the
# other passes read, ins.csv read again on every pass; also on one thread, and parsing the CSV on
# every pass) and, where it fits in this machine's memory, held in memory. Figures: wall time, passes, seconds per pass,
# peak RSS (GNU time), and whether both paths gave the same estimate.
#
#   bench/batch_scale.sh BUILD_DIR [--data DIR] [LENGTH_S ...]   (default lengths: 60 600 3600 18000)
#
# Disk: about 43 bytes per return of returns.csv (7.7 GB for 5 h), in $TMPDIR, removed after
# each length; with --data DIR the sorties are kept in DIR/LENGTH_S and reused by later runs
# (simulating 5 h takes about 20 minutes and 9 GB). The in-memory path needs about 370 bytes per
# return; it is run up to 10 minutes (2.1 GB).
set -euo pipefail
build=$(cd "${1:?build directory}" && pwd)
shift
keep=""
if [ "${1:-}" = "--data" ]; then
  keep=$(mkdir -p "$2" && cd "$2" && pwd)
  shift 2
fi
lengths=("$@")
[ ${#lengths[@]} -eq 0 ] && lengths=(60 600 3600 18000)
calmon="$build/tools/calmon"
work=${keep:-$(mktemp -d "${TMPDIR:-/tmp}/calmon-batch-scale.XXXXXX")}
[ -n "$keep" ] || trap 'rm -rf "$work"' EXIT

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(date -u +%Y-%m-%dT%H:%MZ)"
echo "calmon: $("$calmon" --version)"
# How the shared host lets both cores work, before the runs and after each length: the
# two-thread figures are only as good as its ratios are near 2.
host() { [ -x "$build/bench/bench_host" ] && echo "$("$build/bench/bench_host") ($1)" || true; }
host before
printf '%-8s %-10s %12s %9s %7s %12s %10s %s\n' length path returns wall_s passes s_per_pass peak_MiB estimate
for len in "${lengths[@]}"; do
  dir="$work/$len"
  [ -f "$dir/done" ] || { "$calmon" simulate --scenario production --duration-s "$len" --out "$dir" >/dev/null && touch "$dir/done"; }
  returns=$(($(wc -l <"$dir/returns.csv") - 1))
  paths=(on)
  [ "$len" -le 600 ] && paths=(on one parse off)
  for path in "${paths[@]}"; do
    opts=(--streaming "$path")
    [ "$path" = one ] && opts=(--streaming on --threads 1)
    [ "$path" = parse ] && opts=(--streaming on --no-scratch)
    /usr/bin/time -f '%e %M' -o "$dir/time.txt" \
      "$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/returns.csv" \
      "${opts[@]}" --json >"$dir/$path.json" 2>"$dir/$path.err" || true
    read -r wall rss <"$dir/time.txt"
    python3 - "$dir/$path.json" "$len" "$path" "$returns" "$wall" "$rss" "$dir" <<'EOF'
import json, sys, os
f, length, path, returns, wall, rss, d = sys.argv[1:]
try:
    j = json.load(open(f))
except Exception:
    print(f"{length:<8} {path:<10} {int(returns):>12,} {float(wall):>9.1f}   failed: {open(os.path.join(d, path + '.err')).read()[-300:]}")
    sys.exit(0)
roll = j["parameters"]["boresight_roll"]
same = ""
other = os.path.join(d, "on.json")
if path != "on" and os.path.exists(other):
    o = json.load(open(other))
    same = "same as streamed" if o["parameters"] == j["parameters"] else "DIFFERS from streamed"
label = {"on": "streamed", "one": "stream-1t", "parse": "no-scratch", "off": "memory"}[path]
print(f"{length:<8} {label:<10} {int(returns):>12,} {float(wall):>9.1f} {j['passes']:>7} "
      f"{j['seconds_per_pass']:>12.2f} {int(rss) / 1024:>10.0f} roll {roll['value']:+.5f} +- {roll['sigma']:.5f} deg {same}")
EOF
  done
  [ -n "$keep" ] || rm -rf "$dir"
  host "after ${len} s"
done
