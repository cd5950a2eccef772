#!/usr/bin/env bash
# End to end over a real Cyclone DDS on loopback: calmond on its defaults with a publisher that
# restarts mid-sortie and sends hostile samples, an INS outage that makes the monitor blind (the
# console sees it over DDS), a console that joins late, SIGHUP, SIGTERM; then the sortie's files
# against tests/golden/e2e_step_roll.json.
set -euo pipefail
build=$1
src=$2
export CYCLONEDDS_URI=file://$src/deploy/cyclonedds/loopback.xml
dir=$(mktemp -d)
daemon_pid=
cleanup() {
  [ -n "$daemon_pid" ] && kill -9 "$daemon_pid" 2>/dev/null || true
  [ -n "${CALMON_KEEP:-}" ] && echo "kept $dir" || rm -rf "$dir"
}
trap cleanup EXIT
domain=$(( (RANDOM % 40) + 10 ))  # its own range of DDS domains (each test has one): parallel tests never meet
cat >"$dir/calmon.toml" <<TOML
[sensor]
id = "lidar-e2e"
[ins]
max_lag_s = 2.0
[detection]
blind_after_s = 35.0
[dds]
domain_id = $domain
[daemon]
log_dir = "$dir/logs"
return_rate_hz = 2000.0
sortie_idle_s = 60.0
stream_silence_s = 1.0  # the 50 s INS outage lasts 2.5 s of wall time at 20x
estimator_threads = 2  # the monitor's worker thread, under the sanitizers too
[parameters.boresight_roll]
sigma_deg = 0.001
TOML
"$build/daemon/calmond" -c "$dir/calmon.toml" --check-config >/dev/null
"$build/daemon/calmond" -c "$dir/calmon.toml" --sortie-id e2e >"$dir/daemon.log" 2>&1 &
daemon_pid=$!
for _ in $(seq 50); do grep -q "calmond ready" "$dir/daemon.log" && break; sleep 0.1; done
grep -q "calmond ready" "$dir/daemon.log"

# The operator's console over the whole sortie, alerts as they come.
"$build/tools/calmon-console" --domain "$domain" --alerts-only --plain --duration-s 900 >"$dir/console-live.log" &  # stopped below; long enough for a loaded sanitizer run
console_pid=$!

pub=("$build/tools/calmon-publish" --domain "$domain" --sensor-id lidar-e2e --speed 20)
sim=(sim --duration-s 300 --pulse-rate-hz 2000 --seed 1 --step boresight_roll=0.05@120 --ins-outage-s 170 220)
# The publisher stops at 100 s and a new one takes over: the daemon keeps its sortie.
"${pub[@]}" --hostile-fraction 0.002 "${sim[@]}" --to-s 100 >"$dir/pub1.log"
"${pub[@]}" "${sim[@]}" --from-s 100 >"$dir/pub2.log"
sleep 2
kill -0 "$daemon_pid"  # still running after the hostile samples
kill -INT "$console_pid" 2>/dev/null || true
wait "$console_pid" || true
grep -q "boresight_roll BLIND: .*INS" "$dir/console-live.log"   # the blind alert reached the console over DDS
grep -q "boresight_roll DRIFT" "$dir/console-live.log"

# A console joining now sees the current alerts (transient-local).
"$build/tools/calmon-console" --domain "$domain" --alerts-only --plain --duration-s 3 >"$dir/console.log"
grep -q "boresight_roll DRIFT" "$dir/console.log"

# SIGHUP: a new reference is applied without losing the window; a broken file is refused.
sed -i 's/^\[parameters.boresight_roll\]$/[parameters.boresight_roll]\nreference_deg = 0.05/' "$dir/calmon.toml"
kill -HUP "$daemon_pid"
for _ in $(seq 50); do grep -q "reference calibration and tolerances reloaded" "$dir/daemon.log" && break; sleep 0.1; done
grep -q "reference calibration and tolerances reloaded" "$dir/daemon.log"
echo "[parameters.boresight_roll]" >>"$dir/calmon.toml"  # a duplicate table: invalid TOML
kill -HUP "$daemon_pid"
for _ in $(seq 50); do grep -q "SIGHUP: .*keeping the previous reference" "$dir/daemon.log" && break; sleep 0.1; done
grep -q "SIGHUP: .*keeping the previous reference" "$dir/daemon.log"
kill -0 "$daemon_pid"

kill -TERM "$daemon_pid"
wait "$daemon_pid"
daemon_pid=
grep -q "sortie e2e closed (SIGTERM)" "$dir/daemon.log"
# The INS outage was said, once, while the returns kept coming (and its end).
[ "$(grep -c "INS stream silent: no INS solution" "$dir/daemon.log")" -eq 1 ]
grep -q "INS stream silent: over" "$dir/daemon.log"

python3 - "$dir/logs/lidar-e2e/e2e" "$src/tests/golden/e2e_step_roll.json" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
golden = json.load(open(sys.argv[2]))
summary = json.load(open(d / "summary.json"))            # complete and parseable
health = [json.loads(l) for l in open(d / "health.jsonl")]  # every line whole
alerts = [json.loads(l) for l in open(d / "alerts.jsonl")]
assert not (d / "summary.json.tmp").exists()
# The track: the drift is on the map where it happened, with its message.
track = json.load(open(d / "track.geojson"))
pins = [f for f in track["features"] if f["properties"]["kind"] == "alert"]
assert any(f["properties"]["level"] == "drift" and "DRIFT" in f["properties"]["message"] for f in pins), pins
assert any(f["properties"]["kind"] == "track" and f["properties"]["state"] == "drift" for f in track["features"])
assert len(health) >= 290, len(health)  # one per sensor second of the 300 s sortie, outage included
times = [h["time_s"] for h in health]
assert all(b > a for a, b in zip(times, times[1:])), "a health line written twice or out of order"
start = summary["start_time_s"]
step = start + golden["step_s"]
events = [(a["parameter"], a["level"], a["time_s"]) for a in alerts]
for p, lvl in golden["required"]:
    assert any(e[0] == p and e[1] == lvl for e in events), (p, lvl, events)
for p, lvl in golden["forbidden"]:
    assert not any(e[0] == p and e[1] == lvl for e in events), (p, lvl, events)
if golden["nothing_elevated_before_step"]:
    early = [e for e in events if e[2] < step and e[1] in ("warning", "drift")]
    assert not early, early
drift_t = min(e[2] for e in events if e[0] == "boresight_roll" and e[1] == "drift")
assert step < drift_t < step + golden["drift_within_s"], (drift_t - step)
# Blind during the INS outage, with the INS named, and judged again after it.
o0, o1 = (start + x for x in golden["outage_s"])
for a in alerts:
    if a["level"] == "blind":
        assert o0 < a["time_s"] < o1 + 2, a
        assert golden["blind_reason_contains"] in a["reason"], a
for p in ("boresight_roll", "boresight_pitch", "boresight_yaw"):
    assert any(a["parameter"] == p and a["previous"] == "blind" and a["time_s"] > o1 for a in alerts), (p, events)
during = [h for h in health if o0 + 30 < h["time_s"] < o1]
assert during and all("INS" in h["data_problem"]["reason"] for h in during), during[:1]
# Every line tells the truth from the first block: a real time, and `observable` as the state says.
for h in health:
    assert h["time_s"] > start - 5, h["time_s"]
    for p, v in h["parameters"].items():
        assert v["observable"] == (v["state"] in ("nominal", "warning", "drift")), (p, v)
assert "excluded_by_reason" in health[0]["sortie_blocks"]
for p, st in golden["final_states"].items():
    assert summary["final_estimate"][p]["state"] == st, (p, summary["final_estimate"][p])
cov = summary["coverage"]
assert cov["blocks_used"] >= golden["min_blocks_used"], cov
t = summary["transport"]
assert t["invalid_ins"] + t["time_backwards"] > 0 and t["invalid_returns"] > 0, t  # hostile samples counted
assert summary["alerts"]["drift"] >= 1
print(f"e2e ok: roll drift {drift_t - step:.0f} s after the step, blind during the INS outage, {cov['blocks_used']} blocks, "
      f"{t['invalid_ins'] + t['time_backwards']} bad INS and {t['invalid_returns']} bad returns dropped")
PY

# The sortie's HTML report, as an operator opens it: rendered by a real browser.
bash "$src/tests/report_browser.sh" "$build" "$dir/logs/lidar-e2e/e2e" "$dir/report"
