#!/usr/bin/env bash
# The fault suite over a real Cyclone DDS on loopback. Each case runs calmond on its own domain
# and checks that the monitor goes on estimating and alerting, loses nothing it could keep,
# counts what it could not, and says so once:
#   no-daemon     a console on a domain without a daemon says so
#   unwritable    a log_dir nobody can write: alerts still reach the console over DDS
#   disk-full     the log dir on a small tmpfs fills up mid-sortie, then space returns
#   hostile       samples stamped centuries away (first and throughout), another sensor's
#                 returns, a forged DriftAlert with terminal escapes, a second calmond
#   burst         1.2 M returns in 100-return batches as fast as the publisher can: none lost
#   kill-9        the daemon killed mid-sortie and restarted: one sortie, summarised whole,
#                 the console says STALE meanwhile
#   sighup        SIGHUP with an empty file, a directory, a changed sensor.id
#   history-down  the history database cannot be written at sortie close: said once, the sortie
#                 files complete, and the sortie imported once the database is back; then the
#                 daemon killed while it waits for the database's lock at sortie close: the next
#                 start imports that sortie (nothing lost)
# Usage: e2e_faults.sh BUILD_DIR SOURCE_DIR [CASE...]
set -euo pipefail
build=$1
src=$2
shift 2
cases=("$@")
[ ${#cases[@]} -gt 0 ] || cases=(no-daemon unwritable disk-full hostile burst kill-9 sighup history-down)
export CYCLONEDDS_URI=file://$src/deploy/cyclonedds/loopback.xml
calmond=$build/daemon/calmond
console=$build/tools/calmon-console
peer=$build/tests/calmon-test-peer
root=$(mktemp -d)
pids=()
mounted=
cleanup() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  [ -n "$mounted" ] && umount "$mounted" 2>/dev/null || true
  [ -n "${CALMON_KEEP:-}" ] && echo "kept $root" || rm -rf "$root"
}
trap cleanup EXIT
fail() {
  echo "FAIL [$case]: $*" >&2
  for f in "$dir"/*.log; do echo "--- $f" >&2; tail -20 "$f" >&2; done
  exit 1
}

# config DIR LOG_DIR: a daemon configuration for sensor lidar-f on a fresh domain.
config() {
  domain=$(( (RANDOM % 40) + 90 ))  # this test's own range of DDS domains
  cat >"$1/calmon.toml" <<TOML
[sensor]
id = "lidar-f"
[ins]
max_lag_s = 2.0
[dds]
domain_id = $domain
[daemon]
log_dir = "$2"
return_rate_hz = 2000.0
sortie_idle_s = 60.0
estimator_threads = 2  # the monitor's worker thread, under the sanitizers too
[parameters.boresight_roll]
sigma_deg = 0.001
TOML
}
start_daemon() {  # [prefix command...]
  "$@" "$calmond" -c "$dir/calmon.toml" >>"$dir/daemon.log" 2>&1 &
  daemon_pid=$!
  pids+=("$daemon_pid")
  for _ in $(seq 100); do grep -q "calmond ready" "$dir/daemon.log" && return 0; sleep 0.1; done
  fail "calmond did not start"
}
stop_daemon() {
  kill -TERM "$daemon_pid"
  wait "$daemon_pid" || fail "calmond exited with $? on SIGTERM"
}
start_console() {  # NAME [options]
  local name=$1
  shift
  "$console" --domain "$domain" --alerts-only --plain "$@" >"$dir/$name.log" 2>&1 &
  console_pid=$!
  pids+=("$console_pid")
}
stop_console() {
  kill -INT "$console_pid" 2>/dev/null || true
  wait "$console_pid" || true
}
# publish [sim options]: a 120 s sortie at 2 kHz with a 0.1 degree roll step at 40 s, 40x real time.
publish() {
  "$build/tools/calmon-publish" --domain "$domain" --sensor-id lidar-f --speed 40 \
    sim --duration-s 120 --pulse-rate-hz 2000 --seed 3 --step boresight_roll=0.1@40 "$@" >>"$dir/publish.log"
}
once() {  # PATTERN FILE: exactly one line matches
  local n
  n=$(grep -c -- "$1" "$2" || true)
  [ "$n" -eq 1 ] || fail "'$1' found $n times in $(basename "$2"), expected once"
}
sortie_dir() { find "$1/lidar-f" -mindepth 1 -maxdepth 1 -type d | head -1; }

for case in "${cases[@]}"; do
  dir=$root/$case
  mkdir -p "$dir"
  t0=$SECONDS
  case $case in
  no-daemon)
    config "$dir" "$dir/logs"
    "$console" --domain "$domain" --alerts-only --plain --stale-s 1 --duration-s 2 >"$dir/console.log"
    grep -q "no calmon daemon heard on domain $domain" "$dir/console.log" || fail "the console did not say no daemon"
    grep -q "Check: is calmond running" "$dir/console.log" || fail "the console did not say how to check"
    ;;

  unwritable)
    config "$dir" "/proc/calmon-cannot-write-here"
    start_daemon
    start_console console
    publish
    sleep 2
    kill -0 "$daemon_pid" || fail "calmond died"
    stop_console
    grep -q "boresight_roll DRIFT" "$dir/console.log" || fail "no drift alert over DDS without log files"
    once "sortie files not written: /" "$dir/daemon.log"
    grep -q "ALERT boresight_roll DRIFT" "$dir/daemon.log" || fail "no drift alert in the journal"
    stop_daemon
    grep -q "summary NOT written" "$dir/daemon.log" || fail "the lost summary was not reported"
    ;;

  disk-full)
    logs=$dir/logs
    mkdir -p "$logs"
    how=tmpfs
    if mount -t tmpfs -o size=256k tmpfs "$logs" 2>/dev/null; then
      mounted=$logs
      # Leave about 40 kB: a few dozen health lines, then the disk is full.
      dd if=/dev/zero of="$logs/filler" bs=4k count=54 2>/dev/null || true
      sync
      config "$dir" "$logs"
      start_daemon
    else
      # No mount here (not root): a file-size limit gives the same failed writes (EFBIG).
      how=rlimit
      config "$dir" "$logs"
      start_daemon prlimit --fsize=40000
    fi
    start_console console
    publish --to-s 70
    sleep 1
    kill -0 "$daemon_pid" || fail "calmond died on a full disk"
    grep -q "sortie files not written: " "$dir/daemon.log" || fail "the full disk was not reported"
    # Space returns.
    if [ "$how" = tmpfs ]; then rm -f "$logs/filler"; else prlimit --pid "$daemon_pid" --fsize=unlimited; fi
    publish --from-s 70
    sleep 1
    stop_console
    grep -q "boresight_roll DRIFT" "$dir/console.log" || fail "no drift alert over DDS while the disk was full"
    once "sortie files not written: /" "$dir/daemon.log"
    once "sortie files not written: over" "$dir/daemon.log"
    stop_daemon
    python3 - "$(sortie_dir "$logs")" <<'PY' || fail "sortie files after a full disk"
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
health = [json.loads(l) for l in open(d / "health.jsonl")]   # whole lines only
assert s["log_lines_lost"] > 0, s.get("log_lines_lost")
assert len(health) + s["log_lines_lost"] >= 110, (len(health), s["log_lines_lost"])
assert health[-1]["time_s"] - s["start_time_s"] > 110, "writing did not resume"
print(f"disk-full: {s['log_lines_lost']} lines lost while full, {len(health)} written")
PY
    if [ -n "$mounted" ]; then umount "$mounted"; mounted=; fi
    echo "disk-full ($how): ok"
    ;;

  hostile)
    config "$dir" "$dir/logs"
    # The hostile times are on the wire before any real sample, and throughout.
    start_daemon
    "$peer" --domain "$domain" --sensor-id lidar-f --duration-s 8 times >"$dir/peer-times.log" 2>&1 &
    peers=($!)
    sleep 1
    start_console console --stale-s 3
    "$peer" --domain "$domain" --sensor-id lidar-f --duration-s 6 other >"$dir/peer-other.log" 2>&1 &
    peers+=($!)
    "$peer" --domain "$domain" --sensor-id lidar-f --duration-s 3 forge >"$dir/peer-forge.log" 2>&1 &
    peers+=($!)
    pids+=("${peers[@]}")
    # A second daemon for the same sensor and domain refuses to start.
    if "$calmond" -c "$dir/calmon.toml" >"$dir/second.log" 2>&1; then fail "a second calmond started"; fi
    grep -q "another calmond already monitors sensor 'lidar-f' on DDS domain $domain" "$dir/second.log" ||
      fail "the second calmond did not say why it refused"
    publish
    for p in "${peers[@]}"; do wait "$p" || fail "a peer failed"; done
    sleep 1
    kill -0 "$daemon_pid" || fail "calmond died"
    stop_console
    grep -q "^lidar-f boresight_roll DRIFT" "$dir/console.log" || fail "the real drift did not reach the console"
    grep -q "FORGED \[UNVERIFIED" "$dir/console.log" || fail "the forged alert was not marked"
    if grep "FORGED" "$dir/console.log" | grep -qv UNVERIFIED; then fail "a forged alert shown as real"; fi
    if LC_ALL=C grep -q $'[\x01-\x08\x0b-\x1f\x7f]' "$dir/console.log"; then fail "control characters reached the terminal"; fi
    once "data of another sensor ignored: samples of sensor 'lidar-f-other'" "$dir/daemon.log"
    stop_daemon
    python3 - "$(sortie_dir "$dir/logs")" "$dir/publish.log" <<'PY' || fail "sortie after hostile samples"
import json, re, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
t = s["transport"]
sent = int(re.search(r"sent (\d+) returns", open(sys.argv[2]).read()).group(1))
assert t["time_outliers"] + t["time_backwards"] + t["time_unconfirmed"] > 20, t
assert t["other_sensor"] > 0, t
assert t["time_jumps_back"] == 0, t
# The real returns all reached the estimator but the first batches of the stream (ten confirm it).
assert t["returns_processed"] >= 0.98 * sent, (t["returns_processed"], sent)
assert s["alerts"]["drift"] >= 1 and any(a["parameter"] == "boresight_roll" and a["level"] == "drift" for a in s["alerts"]["list"])
assert s["coverage"]["blocks_used"] > 100, s["coverage"]
print(f"hostile: {t['time_outliers'] + t['time_backwards'] + t['time_unconfirmed']} hostile times and "
      f"{t['other_sensor']} foreign batches dropped, {t['returns_processed']} of {sent} real returns processed")
PY
    ;;

  burst)
    config "$dir" "$dir/logs"
    sed -i 's/^return_rate_hz = 2000.0$/return_rate_hz = 10000.0/' "$dir/calmon.toml"
    start_daemon
    "$build/tools/calmon-publish" --domain "$domain" --sensor-id lidar-f --speed 0 --batch-s 0.01 \
      sim --duration-s 120 --pulse-rate-hz 10000 --seed 5 >>"$dir/publish.log"
    for _ in $(seq 300); do
      grep -q "sortie .* closed" "$dir/daemon.log" && break
      [ "$(grep -c "publishers matched: 0 INS, 0 lidar (were 1 and 1)" "$dir/daemon.log")" -ge 1 ] && break
      sleep 0.2
    done
    sleep 2
    stop_daemon
    python3 - "$(sortie_dir "$dir/logs")" "$dir/publish.log" <<'PY' || fail "returns lost in a burst"
import json, re, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
t = s["transport"]
sent = int(re.search(r"sent (\d+) returns", open(sys.argv[2]).read()).group(1))
lost = sent - t["returns_processed"]
# Only the first nine batches go (with the tenth they confirm the stream's time); nothing thinned or refused.
assert lost == 9 * 100, (sent, t["returns_processed"])
assert s["coverage"]["returns_refused"] == 0 and t["samples_lost"] == 0, (s["coverage"], t)
print(f"burst: {t['returns_processed']} of {sent} returns processed ({lost} before the stream's time was confirmed)")
PY
    ;;

  kill-9)
    config "$dir" "$dir/logs"
    start_daemon
    start_console console --stale-s 2
    publish --to-s 70
    sleep 1
    kill -9 "$daemon_pid"
    wait "$daemon_pid" 2>/dev/null || true
    sleep 3
    start_daemon
    publish --from-s 70
    sleep 1
    stop_daemon
    stop_console
    grep -q "^lidar-f STALE: no health from its daemon" "$dir/console.log" || fail "the console did not show the dead daemon STALE"
    grep -q "^lidar-f daemon heard again" "$dir/console.log" || fail "the console did not see the restarted daemon"
    grep -q "continued in" "$dir/daemon.log" || fail "the restarted daemon did not continue the sortie"
    [ "$(find "$dir/logs/lidar-f" -mindepth 1 -maxdepth 1 -type d | wc -l)" -eq 1 ] || fail "more than one sortie"
    python3 - "$(sortie_dir "$dir/logs")" <<'PY' || fail "summary after kill -9"
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
health = [json.loads(l) for l in open(d / "health.jsonl")]
start = health[0]["time_s"]
assert s["daemon_restarts"] == 1, s["daemon_restarts"]
assert abs(s["start_time_s"] - start) < 1e-6, (s["start_time_s"], start)
assert s["duration_s"] > 110, s["duration_s"]
early = [a for a in s["alerts"]["list"] if a["time_s"] - start < 70]
assert any(a["parameter"] == "boresight_roll" and a["level"] == "drift" for a in early), "the drift before the kill is lost"
assert s["coverage"]["blocks_used"] >= 100, s["coverage"]
print(f"kill-9: one sortie of {s['duration_s']:.0f} s, {len(early)} alerts from before the kill kept")
PY
    ;;

  sighup)
    config "$dir" "$dir/logs"
    start_daemon
    cp "$dir/calmon.toml" "$dir/good.toml"
    : >"$dir/calmon.toml"
    kill -HUP "$daemon_pid"
    sleep 0.5
    rm "$dir/calmon.toml" && mkdir "$dir/calmon.toml"
    kill -HUP "$daemon_pid"
    sleep 0.5
    rmdir "$dir/calmon.toml"
    sed 's/^id = "lidar-f"$/id = "lidar-g"/' "$dir/good.toml" >"$dir/calmon.toml"
    kill -HUP "$daemon_pid"
    sleep 0.5
    kill -0 "$daemon_pid" || fail "calmond died on SIGHUP"
    [ "$(grep -c "SIGHUP: .*keeping the previous reference" "$dir/daemon.log")" -eq 2 ] || fail "bad files were not refused"
    grep -q "SIGHUP: .*empty" "$dir/daemon.log" || fail "the empty file was not named"
    grep -q "SIGHUP: .*directory" "$dir/daemon.log" || fail "the directory was not named"
    grep -q "SIGHUP: sensor.id changed too; these need a restart and were NOT applied" "$dir/daemon.log" ||
      fail "the changed sensor.id was not reported"
    stop_daemon
    ;;

  history-down)
    config "$dir" "$dir/logs"
    sed -i 's/^sortie_idle_s = 60.0$/sortie_idle_s = 2.0/' "$dir/calmon.toml"  # sorties close 2 s after the data
    # The database's directory is a file: the store cannot be opened (as a full or read-only
    # disk, or a server that is down, would fail it).
    : >"$dir/blocker"
    db=$dir/blocker/history.sqlite
    printf '[history]\ndatabase = "%s"\n' "$db" >>"$dir/calmon.toml"
    start_daemon
    start_console console
    publish
    for _ in $(seq 100); do grep -q "report in" "$dir/daemon.log" && break; sleep 0.1; done
    first=$(sortie_dir "$dir/logs")
    grep -q "boresight_roll DRIFT" "$dir/console.log" || fail "no drift alert over DDS"
    once "history database not written: .*blocker/history.sqlite" "$dir/daemon.log"
    grep -q "the next start imports it" "$dir/daemon.log" || fail "the daemon did not say the sortie will be imported"
    [ -s "$first/summary.json" ] || fail "no summary.json"
    grep -q "No history: .*blocker/history.sqlite" "$first/report.html" || fail "the report does not say why it has no history"
    # The database is back while the daemon runs: the next sortie written brings the missed one.
    rm "$dir/blocker"
    publish
    for _ in $(seq 100); do grep -q "sorties it had missed imported" "$dir/daemon.log" && break; sleep 0.1; done
    grep -q "history .*blocker/history.sqlite: 1 sorties it had missed imported" "$dir/daemon.log" ||
      fail "the missed sortie was not imported when the database came back"
    once "history database not written: over" "$dir/daemon.log"
    stop_daemon
    stop_console
    "$build/tools/calmon" history list --db "$db" --json >"$dir/list.json"
    python3 - "$dir/list.json" "$first" <<'PY' || fail "the imported sortie"
import json, sys, pathlib
rows = json.load(open(sys.argv[1]))
s = json.load(open(pathlib.Path(sys.argv[2]) / "summary.json"))
assert len(rows) == 2 and all(r["closed"] for r in rows), rows
r = next(r for r in rows if r["sortie_id"] == s["sortie_id"])
assert r["sensor_id"] == "lidar-f", r
assert r["alerts"]["drift"] == s["alerts"]["drift"] >= 1, (r["alerts"], s["alerts"])
assert r["blocks_used"] == s["coverage"]["blocks_used"], r
roll = r["parameters"]["boresight_roll"]
assert roll["final_state"] == s["final_estimate"]["boresight_roll"]["state"] == "drift", roll
assert roll["final_value"] == s["final_estimate"]["boresight_roll"]["value"], roll
print(f"history-down: said once; the missed sortie {r['sortie_id']} ({r['alerts']['drift']} drift alerts) imported "
      "when the database came back")
PY
    # A crash between summary.json and the database: another process holds the database's write
    # lock, so the daemon waits in its write at sortie close; it is killed there (kill -9). The
    # next start imports the sortie.
    python3 -c 'import sqlite3, sys, time
c = sqlite3.connect(sys.argv[1], isolation_level=None)
c.execute("BEGIN EXCLUSIVE")
open(sys.argv[2], "w").close()
time.sleep(60)' "$db" "$dir/locked" &
    locker=$!
    pids+=("$locker")
    for _ in $(seq 50); do [ -e "$dir/locked" ] && break; sleep 0.1; done
    mv "$dir/daemon.log" "$dir/daemon-first.log"
    start_daemon
    publish
    for _ in $(seq 100); do grep -q "track in" "$dir/daemon.log" && break; sleep 0.1; done
    grep -q "track in" "$dir/daemon.log" || fail "the sortie did not close"
    sleep 0.5
    kill -9 "$daemon_pid"
    wait "$daemon_pid" 2>/dev/null || true
    ! grep -q "in the history" "$dir/daemon.log" || fail "the database was written despite the lock"
    kill "$locker"
    wait "$locker" 2>/dev/null || true
    mv "$dir/daemon.log" "$dir/daemon-killed.log"
    start_daemon
    grep -q "history .*blocker/history.sqlite: 1 sorties imported" "$dir/daemon.log" ||
      fail "the sortie of the killed daemon was not imported at the next start"
    stop_daemon
    [ "$("$build/tools/calmon" history list --db "$db" --json | python3 -c 'import json,sys; print(sum(r["closed"] for r in json.load(sys.stdin)))')" -eq 3 ] ||
      fail "not all three sorties in the database"
    ;;

  *)
    echo "unknown case $case" >&2
    exit 2
    ;;
  esac
  echo "$case: ok ($((SECONDS - t0)) s)"
done
