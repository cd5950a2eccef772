#!/usr/bin/env bash
# A multibeam sortie through the real daemon over DDS: calmon-publish simulates two sonar
# transects (5 Hz pings of 101 beams over a flat seafloor, small vessel motion); calmond runs the
# fan model from its configuration. With the installed boresight as reference, roll is judged
# and stays nominal; a 0.1 degree roll step in the second line raises a drift alert on roll; pitch
# and yaw, which transects over a flat floor cannot decide, are said to be blind with the reason.
set -euo pipefail
build=$1
src=$2
export CYCLONEDDS_URI=file://$src/deploy/cyclonedds/loopback.xml
dir=$(mktemp -d)
daemon_pid=
cleanup() {
  [ -n "$daemon_pid" ] && kill -9 "$daemon_pid" 2>/dev/null || true
  rm -rf "$dir"
}
trap cleanup EXIT
domain=$(( (RANDOM % 9) + 1 ))  # this test's own range of DDS domains (1-9; 0 is the default; Cyclone ports end near 232)
cat >"$dir/calmon.toml" <<TOML
[sensor]
id = "sonar0"
model = "multibeam_fan"
sigma_range_m = 0.05
sigma_scan_angle_deg = 0.02
[ins]
# POS MV-class, as the simulator makes it: white errors only.
sigma_roll_deg = 0.01
sigma_pitch_deg = 0.01
sigma_heading_deg = 0.02
sigma_north_m = 0.05
sigma_east_m = 0.05
sigma_down_m = 0.05
correlated_sigma_roll_deg = 0.0
correlated_sigma_pitch_deg = 0.0
correlated_sigma_heading_deg = 0.0
correlated_sigma_north_m = 0.0
correlated_sigma_east_m = 0.0
correlated_sigma_down_m = 0.0
[dds]
domain_id = $domain
[daemon]
log_dir = "$dir/logs"
return_rate_hz = 1000
[parameters.boresight_roll]
reference_deg = 0.3
[parameters.boresight_pitch]
reference_deg = -0.2
[parameters.boresight_yaw]
reference_deg = 0.5
TOML
"$build/daemon/calmond" -c "$dir/calmon.toml" --sortie-id mb >"$dir/daemon.log" 2>&1 &
daemon_pid=$!
for _ in $(seq 50); do grep -q "calmond ready" "$dir/daemon.log" && break; sleep 0.1; done
"$build/tools/calmon-publish" --domain "$domain" --speed 20 --sensor-id sonar0 sim --scenario multibeam-transects \
  --step boresight_roll=0.1@400 >"$dir/pub.log"
sleep 1
kill -TERM "$daemon_pid"
wait "$daemon_pid"
daemon_pid=
python3 - "$dir/logs/sonar0/mb" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
health = [json.loads(l) for l in open(d / "health.jsonl")]
cov = s["coverage"]
assert cov["returns_dropped"] == 0, cov           # the beams of a ping share its time: none is a duplicate
assert cov["blocks_used"] >= 0.9 * (cov["blocks_used"] + cov["blocks_excluded"]), cov
t0 = s["start_time_s"]
first = [h for h in health if t0 + 60 < h["time_s"] < t0 + 300]
judged = sum(h["parameters"]["boresight_roll"]["observable"] for h in first) / len(first)
assert judged >= 0.8, judged
assert all(h["parameters"]["boresight_roll"]["state"] != "drift" for h in first), "drift before the step"
alerts = s["alerts"]["list"]
drift = [a for a in alerts if a["parameter"] == "boresight_roll" and a["level"] == "drift"]
assert drift and drift[0]["time_s"] > t0 + 400, drift
blind = {a["parameter"]: a for a in alerts if a["level"] == "blind"}
assert {"boresight_pitch", "boresight_yaw"} <= set(blind), blind
# The advice speaks of the vessel and the line plan, not of an aircraft.
assert "vessel" in blind["boresight_pitch"]["advice"] and "aircraft" not in blind["boresight_pitch"]["advice"], blind["boresight_pitch"]
print(f"multibeam sortie ok: roll judged {judged:.0%} before the step, drift {drift[0]['time_s'] - t0 - 400:.0f} s after it")
PY
