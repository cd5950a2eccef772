#!/usr/bin/env bash
# Under systemd calmond logs to the journal with each line's priority, so `journalctl -p warning`
# finds warnings and drifts. Without journald on this machine, the test listens on the journal's
# own socket (/run/systemd/journal/socket, the native protocol: KEY=VALUE lines per datagram),
# starts calmond with stdout on a stream that JOURNAL_STREAM names, as systemd does, and reads
# what arrives: a start-up warning at PRIORITY=4, plain progress at PRIORITY=6. Skipped (77) where
# a real journald owns the socket.
set -euo pipefail
build=$1
calmond="$build/daemon/calmond"
sock=/run/systemd/journal/socket
if [ -S "$sock" ]; then
  echo "a journald listens on $sock here: not replacing it (skipped)"
  exit 77
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "needs root to create $sock (skipped)"
  exit 77
fi
dir=$(mktemp -d)
listener=""
cleanup() {
  [ -n "$listener" ] && kill "$listener" 2>/dev/null || true
  rm -f "$sock"
  rmdir /run/systemd/journal 2>/dev/null || true
  rm -rf "$dir"
}
trap cleanup EXIT
mkdir -p /run/systemd/journal
python3 - "$sock" "$dir/journal.txt" <<'PY' &
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
s.bind(sys.argv[1])
with open(sys.argv[2], "ab", buffering=0) as out:
    while True:
        data = s.recv(1 << 20)
        out.write(data.replace(b"\n", b"\t") + b"\n")
PY
listener=$!
for _ in $(seq 50); do [ -S "$sock" ] && break; sleep 0.1; done
[ -S "$sock" ] || { echo "FAIL: no listener on $sock"; exit 1; }

domain=$(( (RANDOM % 3) + 230 ))
cat >"$dir/calmon.toml" <<TOML
[sensor]
id = "lidar-j"
[dds]
domain_id = $domain
[daemon]
log_dir = "$dir/logs"
[parameters.boresight_pitch]
sigma_deg = 0.5
TOML
# stdout on a file whose device:inode JOURNAL_STREAM names, as systemd's stream to the journal.
: >"$dir/stdout"
stream=$(stat -c '%d:%i' "$dir/stdout")
JOURNAL_STREAM=$stream "$calmond" -c "$dir/calmon.toml" --run-for-s 2 >"$dir/stdout" 2>"$dir/stderr"
sleep 0.3
fail() {
  echo "FAIL: $*"
  echo "--- journal"; cat "$dir/journal.txt" || true
  echo "--- stdout"; cat "$dir/stdout"; echo "--- stderr"; cat "$dir/stderr"
  exit 1
}
grep -q "PRIORITY=4.*MESSAGE=boresight_pitch: reference sigma 0.5 deg exceeds its tolerance" "$dir/journal.txt" ||
  grep -q "MESSAGE=boresight_pitch: reference sigma 0.5 deg exceeds its tolerance.*PRIORITY=4" "$dir/journal.txt" ||
  fail "the start-up warning did not reach the journal at priority 4 (warning)"
grep "calmond ready" "$dir/journal.txt" | grep -q "PRIORITY=6" || fail "'calmond ready' did not reach the journal at priority 6 (info)"
grep -q "SYSLOG_IDENTIFIER=calmond" "$dir/journal.txt" || fail "no SYSLOG_IDENTIFIER=calmond"
[ ! -s "$dir/stdout" ] || fail "lines went to stdout as well as to the journal"
head -2 "$dir/journal.txt" | cut -c1-160
# Not a journal stream (stdout elsewhere): plain timestamped lines on stdout, nothing sent.
: >"$dir/journal.txt"
JOURNAL_STREAM=$stream "$calmond" -c "$dir/calmon.toml" --run-for-s 1 >"$dir/plain" 2>&1
grep -q "WARNING\|warning" "$dir/plain" || fail "no warning on a plain stdout"
sleep 0.2
[ ! -s "$dir/journal.txt" ] || fail "a plain stdout still sent to the journal"
echo "journal priorities ok"
