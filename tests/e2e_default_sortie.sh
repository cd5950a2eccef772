#!/usr/bin/env bash
# Defaults fit together: a default `calmon-publish sim` sortie (short-crested travelling sea,
# Hs 1 m, POS AV-class INS) through a `calmond` on its defaults (only its DDS domain and log
# directory set) is judged nearly all the time, its sea measured, and nothing alerted.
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
domain=$(( (RANDOM % 40) + 50 ))  # this test's own range of DDS domains
cat >"$dir/calmon.toml" <<TOML
[dds]
domain_id = $domain
[daemon]
log_dir = "$dir/logs"
TOML
"$build/daemon/calmond" -c "$dir/calmon.toml" --sortie-id default >"$dir/daemon.log" 2>&1 &
daemon_pid=$!
for _ in $(seq 50); do grep -q "calmond ready" "$dir/daemon.log" && break; sleep 0.1; done
# The publisher's defaults but for the pulse rate (4 kHz, inside the 2-4 kHz of production
# lidars and light enough to simulate at ten times real time) and the length.
"$build/tools/calmon-publish" --domain "$domain" --speed 10 sim --duration-s 180 --pulse-rate-hz 4000 >"$dir/pub.log"
sleep 1
kill -TERM "$daemon_pid"
wait "$daemon_pid"
daemon_pid=
python3 - "$dir/logs/lidar0/default" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
s = json.load(open(d / "summary.json"))
health = [json.loads(l) for l in open(d / "health.jsonl")]
cov = s["coverage"]
total = cov["blocks_used"] + cov["blocks_excluded"]
assert cov["blocks_used"] >= 0.9 * total, cov
assert cov["excluded_by_reason"]["rough_surface"] <= 0.05 * total, cov
# After the first 40 s (the window calibrating its uncertainty), roll and pitch are judged.
t0 = s["start_time_s"]
later = [h for h in health if h["time_s"] > t0 + 40]
for p in ("boresight_roll", "boresight_pitch"):
    judged = sum(h["parameters"][p]["observable"] for h in later) / len(later)
    assert judged >= 0.9, (p, judged)
rough = later[-1]["roughness_m"]
assert abs(rough - 0.25) < 0.25 * 0.25, rough   # Hs 1 m: 0.25 m RMS, measured from a 0.05 m start
elevated = [a for a in s["alerts"]["list"] if a["level"] in ("warning", "drift", "blind")]
assert not elevated, elevated
print(f"default sortie ok: {cov['blocks_used']}/{total} blocks used, roll/pitch judged after 40 s, sea {rough:.3f} m, no alert")
PY
# The track for QGIS / Google Earth, written at sortie close beside the summary and again, the
# same, by `calmon report` from the logs: GeoJSON with [longitude, latitude, height] along the
# positions of health.jsonl, one stretch per state.
d="$dir/logs/lidar0/default"
cp "$d/track.geojson" "$dir/track-daemon.geojson"
cp "$d/report.html" "$dir/report-daemon.html"
"$build/tools/calmon" report "$d" --track "$dir/track-report.geojson" >"$dir/report.log"
cmp "$dir/track-daemon.geojson" "$dir/track-report.geojson"
# The report, history section included, is the same from the daemon and from the tool (which
# finds the daemon's default database, history.sqlite in the log directory).
cmp "$dir/report-daemon.html" "$d/report.html"
grep -q '<svg[^>]*id="hist-0"' "$d/report.html"
python3 - "$d" "$dir/track-report.geojson" <<'PY'
import json, sys, pathlib
d = pathlib.Path(sys.argv[1])
t = json.load(open(sys.argv[2]))
assert t["type"] == "FeatureCollection", t["type"]
health = [json.loads(l) for l in open(d / "health.jsonl")]
pos = [h["position"] for h in health if "position" in h]
assert len(pos) >= 0.9 * len(health), (len(pos), len(health))
track = [f for f in t["features"] if f["properties"]["kind"] == "track"]
assert track and all(f["geometry"]["type"] in ("LineString", "Point") for f in track)
coords = [c for f in track for c in (f["geometry"]["coordinates"] if f["geometry"]["type"] == "LineString" else [f["geometry"]["coordinates"]])]
# GeoJSON order: longitude first; every health position is on the track.
lon = {round(p["longitude_deg"], 9) for p in pos}
assert all(round(c[0], 9) in lon for c in coords), "coordinates are not [longitude, latitude, height]"
assert abs(coords[0][1] - pos[0]["latitude_deg"]) < 1e-9 and abs(coords[0][2] - pos[0]["height_m"]) < 1e-6
states = [f["properties"]["state"] for f in track]
assert "nominal" in states, states
# Consecutive stretches join (no gap in the line).
for a, b in zip(track, track[1:]):
    if a["geometry"]["type"] == "LineString" and b["geometry"]["type"] == "LineString":
        assert a["geometry"]["coordinates"][-1] == b["geometry"]["coordinates"][0]
print(f"track ok: {len(track)} stretches ({', '.join(sorted(set(states)))}), {len(coords)} points")
PY
# The sortie is in the default history database (SQLite in WAL mode in the log directory), as
# summary.json says it.
grep -q "sortie default: stored in the history .*/logs/history.sqlite" "$dir/daemon.log"
"$build/tools/calmon" history list --db "$dir/logs/history.sqlite" --json >"$dir/history.json"
python3 - "$dir/history.json" "$d/summary.json" "$dir/logs/history.sqlite" <<'PY'
import json, sqlite3, sys
rows = json.load(open(sys.argv[1]))
s = json.load(open(sys.argv[2]))
assert len(rows) == 1 and rows[0]["sortie_id"] == "default" and rows[0]["closed"], rows
r = rows[0]
assert r["start_time_s"] == s["start_time_s"] and r["blocks_used"] == s["coverage"]["blocks_used"], (r, s["coverage"])
for p in ("boresight_roll", "boresight_pitch"):
    q = r["parameters"][p]
    assert q["final_value"] == s["final_estimate"][p]["value"], (p, q)
    assert q["windows_combined"] >= 1 and q["sortie_sigma"] > 0, (p, q)
    # The default sortie's truth is the installed calibration (zero): the sortie's estimate
    # within 4 of its sigmas.
    assert abs(q["sortie_value"]) < 4 * q["sortie_sigma"], (p, q)
db = sqlite3.connect(sys.argv[3])
assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
assert db.execute("SELECT MAX(version) FROM calmon_schema").fetchone()[0] >= 2
print(f"history ok: sortie default stored, roll {r['parameters']['boresight_roll']['sortie_value']:+.4f} "
      f"+/- {r['parameters']['boresight_roll']['sortie_sigma']:.4f} deg over {r['parameters']['boresight_roll']['windows_combined']} windows")
PY
