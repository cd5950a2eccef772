#!/usr/bin/env bash
# Soak: an hour (by default) of 10 kHz lidar and 200 Hz INS through calmond over Cyclone DDS on
# loopback, on the daemon's default configuration, replayed faster than real time. Samples the
# daemon's RSS and CPU every 10 s of wall time and checks that nothing was lost.
#   bench/soak.sh BUILD_DIR [SORTIE_S] [SPEED]      (defaults: 3600 s of data at 10x)
set -euo pipefail
build=${1:?usage: soak.sh BUILD_DIR [SORTIE_S] [SPEED]}
sortie_s=${2:-3600}
speed=${3:-10}
src=$(cd "$(dirname "$0")/.." && pwd)
export CYCLONEDDS_URI=file://$src/deploy/cyclonedds/loopback.xml
dir=$(mktemp -d)
daemon_pid=
trap '[ -n "$daemon_pid" ] && kill -9 "$daemon_pid" 2>/dev/null; rm -rf "$dir"' EXIT
domain=$(( (RANDOM % 20) + 210 ))  # not the tests' domains
"$build/daemon/calmond" --print-default-config |
  sed -e "s/^domain_id = .*/domain_id = $domain/" -e "s|^log_dir = .*|log_dir = \"$dir/logs\"|" >"$dir/calmon.toml"
"$build/daemon/calmond" -c "$dir/calmon.toml" --sortie-id soak >"$dir/daemon.log" 2>&1 &
daemon_pid=$!
for _ in $(seq 100); do grep -q "calmond ready" "$dir/daemon.log" && break; sleep 0.1; done
tick=$(getconf CLK_TCK)
sample() {  # wall_s rss_MiB cpu_s
  local rss cpu
  rss=$(awk '/^VmRSS/ {print $2}' /proc/"$daemon_pid"/status)
  cpu=$(awk -v t="$tick" '{print ($14 + $15) / t}' /proc/"$daemon_pid"/stat)
  echo "$SECONDS $((rss / 1024)) $cpu"
}
start=$SECONDS
"$build/tools/calmon-publish" --domain "$domain" --sensor-id lidar0 --speed "$speed" \
  sim --duration-s "$sortie_s" --pulse-rate-hz 10000 --seed 7 >"$dir/publish.log" 2>&1 &
pub_pid=$!
: >"$dir/samples.txt"
while kill -0 "$pub_pid" 2>/dev/null; do
  sample >>"$dir/samples.txt"
  sleep 10
done
wait "$pub_pid"
sleep 2
sample >>"$dir/samples.txt"
kill -TERM "$daemon_pid"
wait "$daemon_pid"
daemon_pid=
wall=$((SECONDS - start))
echo "soak: $sortie_s s of 10 kHz data at ${speed}x through calmond on its defaults, $wall s of wall time, on $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores"
python3 - "$dir/samples.txt" "$dir/logs/lidar0/soak/summary.json" "$dir/publish.log" "$wall" <<'PY'
import json, re, sys
rows = [tuple(map(float, l.split())) for l in open(sys.argv[1]) if l.strip()]
s = json.load(open(sys.argv[2]))
sent = int(re.search(r"sent (\d+) returns", open(sys.argv[3]).read()).group(1))
wall = float(sys.argv[4])
t = s["transport"]
print("| wall s | RSS MiB | CPU % of one core (last interval) |\n| --- | --- | --- |")
step = max(1, len(rows) // 12)
for i in range(0, len(rows), step):
    w, rss, cpu = rows[i]
    if i == 0:
        pct = 0.0
    else:
        pw, _, pc = rows[i - step] if i - step >= 0 else rows[0]
        pct = 100.0 * (cpu - pc) / max(w - pw, 1e-9)
    print(f"| {w - rows[0][0]:.0f} | {rss:.0f} | {pct:.0f} |")
rss = [r[1] for r in rows]
half = rss[len(rss) // 2:]
cpu_total = rows[-1][2]
print(f"\nreturns sent {sent}, received {t['returns_received']}, processed {t['returns_processed']}; "
      f"refused {s['coverage']['returns_refused']}; DDS samples lost {t['samples_lost']}")
print(f"RSS {min(rss):.0f}-{max(rss):.0f} MiB (second half {min(half):.0f}-{max(half):.0f} MiB); "
      f"CPU {cpu_total:.0f} s in {wall:.0f} s ({100 * cpu_total / wall:.0f} % of one core); "
      f"{s['coverage']['blocks_used']} blocks used, {s['alerts']['count']} alerts")
# The first nine batches of the stream (100 returns each at 10 kHz) establish its time and are
# not used; anything else missing is lost.
unconfirmed = 9 * 100
ok = t["returns_processed"] == sent - unconfirmed and t["samples_lost"] == 0 and s["coverage"]["returns_refused"] == 0
print(f"nothing lost (all but the {unconfirmed} returns that establish the stream's time)" if ok else "LOST DATA")
sys.exit(0 if ok else 1)
PY
