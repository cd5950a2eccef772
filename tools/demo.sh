#!/usr/bin/env bash
# README command 1: set up, build, and run the main job on its embedded default: a simulated
# production sortie published over real DDS (loopback) through the daemon, with a boresight
# roll step of 0.05 degree half-way; the daemon detects it and alerts, the console shows it,
# and the sortie's health files are written. About a minute.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
bash "$here/tools/setup.sh"
out=${CALMON_DEMO_DIR:-$here/demo-out}
b="$here/build"
export CYCLONEDDS_URI=file://$here/deploy/cyclonedds/loopback.xml
rm -rf "$out/logs"
mkdir -p "$out"
daemon_pid=
cleanup() { [ -n "$daemon_pid" ] && kill -TERM "$daemon_pid" 2>/dev/null || true; }
trap cleanup EXIT

echo
echo "== calmond on its embedded default configuration (calmond --print-default-config)"
"$b/daemon/calmond" --log-dir "$out/logs" --sortie-id demo &
daemon_pid=$!
sleep 1
echo "== calmon-console: the operator's table every 15 s"
"$b/tools/calmon-console" --plain --refresh-s 15 --duration-s 62 &
console_pid=$!
echo "== calmon-publish: a 300 s production line at 10 kHz, played 5x faster;"
echo "   boresight_roll steps by +0.05 degree at t = 150 s"
"$b/tools/calmon-publish" --speed 5 sim --duration-s 300 --pulse-rate-hz 10000 \
  --step boresight_roll=0.05@150
sleep 2
kill -TERM "$daemon_pid"
wait "$daemon_pid"
daemon_pid=
wait "$console_pid" 2>/dev/null || true
dir="$out/logs/lidar0/demo"
echo
echo "== The sortie's files in $dir:"
ls -l "$dir"
python3 - "$dir/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"sortie {s['sortie_id']}: {s['duration_s']:.0f} s of data, {s['coverage']['blocks_used']} blocks used, "
      f"{s['alerts']['count']} state changes ({s['alerts']['drift']} drift, {s['alerts']['warning']} warning)")
t0 = s["start_time_s"]
for a in s["alerts"]["list"]:
    if a["level"] in ("warning", "drift"):
        print(f"  t = {a['time_s'] - t0:5.0f} s  {a['message']}")
print("final estimate:")
for p, v in s["final_estimate"].items():
    print(f"  {p:16s} {v['value']:+.4f} +/- {v['sigma']:.4f} {v['unit']}  {v['state']}")
PY
echo
echo "== The sortie in the history database ($out/logs/history.sqlite; calmon history trend PARAMETER"
echo "   draws the trend once there are three sorties):"
"$b/tools/calmon" history list --db "$out/logs/history.sqlite"
