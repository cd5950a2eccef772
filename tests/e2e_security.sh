#!/usr/bin/env bash
# DDS Security end to end (Cyclone's authentication, access control and crypto plugins): with the
# PKI of deploy/security/make-pki.sh, the permitted roles work together (a replayed sortie with a
# roll step reaches the daemon, its drift alert reaches the console), and
#   - a participant without a certificate can neither feed the daemon nor show an alert,
#   - an authenticated participant whose permissions do not allow it cannot publish alerts,
#     estimates or sensor data (its writers are refused).
set -euo pipefail
build=$1
src=$2
dir=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  [ -n "${CALMON_KEEP:-}" ] && echo "kept $dir" || rm -rf "$dir"
}
trap cleanup EXIT
fail() {
  echo "FAIL: $*" >&2
  for f in "$dir"/*.log; do echo "--- $f" >&2; tail -15 "$f" >&2; done
  exit 1
}
domain=$(( (RANDOM % 40) + 130 ))  # this test's own range of DDS domains
"$src/deploy/security/make-pki.sh" "$dir/pki" calmon "$domain" >/dev/null
net=file://$src/deploy/cyclonedds/loopback.xml
as() { echo "$net,file://$dir/pki/cyclonedds-$1.xml"; }
cat >"$dir/calmon.toml" <<TOML
[sensor]
id = "lidar-s"
[dds]
domain_id = $domain
[daemon]
log_dir = "$dir/logs"
return_rate_hz = 2000.0
[parameters.boresight_roll]
sigma_deg = 0.001
TOML
CYCLONEDDS_URI=$(as calmond) "$build/daemon/calmond" -c "$dir/calmon.toml" >"$dir/daemon.log" 2>&1 &
daemon_pid=$!
pids+=("$daemon_pid")
for _ in $(seq 100); do grep -q "calmond ready" "$dir/daemon.log" && break; sleep 0.1; done
grep -q "calmond ready" "$dir/daemon.log" || fail "calmond did not start with DDS Security"
CYCLONEDDS_URI=$(as console) "$build/tools/calmon-console" --domain "$domain" --alerts-only --plain --duration-s 40 \
  >"$dir/console.log" 2>&1 &
console_pid=$!
pids+=("$console_pid")
pub=("$build/tools/calmon-publish" --domain "$domain" --sensor-id lidar-s)
sim=(sim --duration-s 120 --pulse-rate-hz 2000 --seed 4 --step boresight_roll=0.1@40)

# 1. No certificate: the daemon never matches it, nothing is received.
if CYCLONEDDS_URI=$net "${pub[@]}" --wait-s 4 --speed 0 "${sim[@]}" --to-s 10 >"$dir/unauth-pub.log" 2>&1; then
  grep -q "sent 0 returns" "$dir/unauth-pub.log" || true
fi
CYCLONEDDS_URI=$net "$build/tests/calmon-test-peer" --domain "$domain" --sensor-id lidar-s --duration-s 3 forge \
  >"$dir/unauth-forge.log" 2>&1 || true
sleep 1
if grep -q "sortie .* started" "$dir/daemon.log"; then fail "data from a participant without a certificate reached the daemon"; fi

# 2. Authenticated but not permitted: a console identity may not write alerts or sensor data.
status=0
CYCLONEDDS_URI=$(as console) "$build/tests/calmon-test-peer" --domain "$domain" --sensor-id lidar-s --duration-s 2 forge \
  >"$dir/console-forge.log" 2>&1 || status=$?
[ "$status" -eq 3 ] && grep -q "Not Allowed By Security" "$dir/console-forge.log" || fail "a console identity could write alerts"
status=0
CYCLONEDDS_URI=$(as console) "$build/tests/calmon-test-peer" --domain "$domain" --sensor-id lidar-s --duration-s 2 times \
  >"$dir/console-times.log" 2>&1 || status=$?
[ "$status" -eq 3 ] || fail "a console identity could write sensor data"
status=0
CYCLONEDDS_URI=$(as ins) "$build/tests/calmon-test-peer" --domain "$domain" --sensor-id lidar-s --duration-s 2 other \
  >"$dir/ins-returns.log" 2>&1 || status=$?
[ "$status" -eq 3 ] || fail "an INS identity could write lidar returns"

# 3. The permitted replay identity: the sortie is monitored, the drift reaches the console.
CYCLONEDDS_URI=$(as replay) "${pub[@]}" --speed 20 "${sim[@]}" >"$dir/publish.log" 2>&1 || fail "the replay identity could not publish"
sleep 2
kill -INT "$console_pid" 2>/dev/null || true
wait "$console_pid" || true
kill -TERM "$daemon_pid"
wait "$daemon_pid" || fail "calmond exit status $?"
grep -q "^lidar-s boresight_roll DRIFT" "$dir/console.log" || fail "the drift alert did not reach the permitted console"
if grep -q "FORGED" "$dir/console.log"; then fail "a forged alert reached the console"; fi
python3 - "$dir/logs/lidar-s" "$dir/publish.log" <<'PY' || fail "sortie under DDS Security"
import json, re, sys, pathlib
d = next(pathlib.Path(sys.argv[1]).iterdir())
s = json.load(open(d / "summary.json"))
sent = int(re.search(r"sent (\d+) returns", open(sys.argv[2]).read()).group(1))
t = s["transport"]
assert t["returns_received"] == sent, (t["returns_received"], sent)  # only the permitted publisher's
assert any(a["parameter"] == "boresight_roll" and a["level"] == "drift" for a in s["alerts"]["list"])
print(f"security ok: {t['returns_received']} returns from the permitted replay, none from the others")
PY
