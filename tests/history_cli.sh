#!/usr/bin/env bash
# `calmon history` through its command line on a campaign of sortie directories in calmond's file
# format (written here by Python, not by calmon): import (idempotent), list and its filters,
# trend against an independent weighted least-squares fit, the report's section across sorties,
# and, when CALMON_TEST_POSTGRESQL_URL names a server (tests/with_postgresql.sh starts one),
# sync from SQLite to PostgreSQL and the same answers from both.
# Usage: history_cli.sh CALMON
set -euo pipefail
calmon=$1
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }

# Eight sorties two days apart; boresight_roll creeps by 0.0015 deg a sortie (0.0105 deg in all)
# with window sigmas of 0.002 deg; health lines every second for 600 s (the windows combined are
# 180 s apart: 4 per sortie). Sortie 8 is still open (no summary.json).
python3 - "$dir/logs" <<'PY'
import json, pathlib, random, sys
random.seed(11)
root = pathlib.Path(sys.argv[1]) / "lidar-h"
for k in range(8):
    d = root / f"2026120{k}T0800Z"
    d.mkdir(parents=True)
    start = 1.4e9 + k * 2 * 86400
    truth = 0.0015 * k
    with open(d / "health.jsonl", "w") as h:
        for i in range(600):
            t = start + i + 1
            judged = i >= 20
            v = truth + random.gauss(0, 0.002)
            line = {"time_s": t, "position": {"latitude_deg": 43.0 + i * 1e-5, "longitude_deg": 5.0, "height_m": 400.0},
                    "sortie_blocks": {"used": i + 1, "excluded": 0, "excluded_by_reason": {}},
                    "parameters": {"boresight_roll": {"value": v, "sigma": 0.002, "unit": "deg",
                                                      "state": "nominal" if judged else "unobservable",
                                                      "reference": 0.0, "tolerance": 0.02, "statistic": -5.0}}}
            h.write(json.dumps(line) + "\n")
    open(d / "alerts.jsonl", "w").close()
    if k < 7:
        json.dump({"sensor_id": "lidar-h", "sortie_id": d.name, "start_time_s": start, "end_time_s": start + 600,
                   "window_s": 60.0, "estimate_spacing_s": 180.0,
                   "coverage": {"blocks_used": 600, "blocks_excluded": 0, "excluded_by_reason": {}, "returns_released": 6000000},
                   "alerts": {"count": 0, "drift": 0, "warning": 0, "blind": 0, "list": []},
                   "final_estimate": {"boresight_roll": {"value": v, "sigma": 0.002, "unit": "deg", "state": "nominal"}},
                   "daemon_restarts": 0}, open(d / "summary.json", "w"))
PY
db=$dir/laptop.sqlite
"$calmon" history import "$dir/logs" --db "$db" >"$dir/import1.txt"
grep -q ": 8 sorties stored, 0 updated, 0 already stored, 0 unreadable" "$dir/import1.txt" || fail "$(cat "$dir/import1.txt")"
"$calmon" history import "$dir/logs" --db "$db" >"$dir/import2.txt"
grep -q ": 0 sorties stored, 0 updated, 8 already stored, 0 unreadable" "$dir/import2.txt" || fail "import twice: $(cat "$dir/import2.txt")"
"$calmon" history list --db "$db" >"$dir/list.txt"
grep -q "8 sorties" "$dir/list.txt" && grep -q "(not closed)" "$dir/list.txt" || fail "list: $(cat "$dir/list.txt")"
"$calmon" history list --db "$db" --json >"$dir/list.json"
"$calmon" history list --db "$db" --json --since 2024-05-21 >"$dir/since.json"
"$calmon" history list --db "$db" --json --sensor nobody >"$dir/nobody.json"
if "$calmon" history list --db "$db" --since "last tuesday" 2>"$dir/baddate.txt"; then fail "a bad date was taken"; fi
grep -q "is not a date" "$dir/baddate.txt" || fail "bad date: $(cat "$dir/baddate.txt")"
"$calmon" history trend boresight_roll --db "$db" --json >"$dir/trend.json"
"$calmon" history trend boresight_roll --db "$db" >"$dir/trend.txt"
grep -q "CREEP" "$dir/trend.txt" || fail "trend: $(cat "$dir/trend.txt")"
python3 - "$dir" <<'PY'
import json, math, pathlib, sys
d = pathlib.Path(sys.argv[1])
rows = json.load(open(d / "list.json"))
assert len(rows) == 8 and sum(r["closed"] for r in rows) == 7, [(r["sortie_id"], r["closed"]) for r in rows]
# 1.4e9 GPS s is 2024-05-17T16:53:02Z; sorties every 2 days: from 2024-05-21 on, sorties 3..8.
assert len(json.load(open(d / "since.json"))) == 6
assert json.load(open(d / "nobody.json")) == []
# Each sortie's estimate, from its health lines by the documented rule (judged windows 180 s
# apart from the first, weighted mean, sigma widened by their scatter), computed here afresh.
expected = []
for r in rows:
    lines = [json.loads(l) for l in open(d / "logs" / "lidar-h" / r["sortie_id"] / "health.jsonl")]
    taken, last = [], None
    for h in lines:
        p = h["parameters"]["boresight_roll"]
        if p["state"] != "nominal" or (last is not None and h["time_s"] < last + 180):
            continue
        last = h["time_s"]
        taken.append((p["value"], p["sigma"]))
    sw = sum(1 / s**2 for _, s in taken)
    mean = sum(v / s**2 for v, s in taken) / sw
    chi2 = sum(((v - mean) / s) ** 2 for v, s in taken)
    sigma = math.sqrt(1 / sw) * math.sqrt(max(1.0, chi2 / (len(taken) - 1)))
    q = r["parameters"]["boresight_roll"]
    assert q["windows_combined"] == len(taken) == 4, q
    assert abs(q["sortie_value"] - mean) < 1e-12 and abs(q["sortie_sigma"] - sigma) < 1e-12, (q, mean, sigma)
    expected.append((r, mean, sigma))
tr = json.load(open(d / "trend.json"))
assert tr["sorties_with_estimate"] == 8, tr
# The trend against a weighted least-squares line fitted here (days of the sorties' mid times).
pts = [(row["t_days"], row["value"], row["sigma"]) for row in tr["rows"]]
sw = sum(1 / s**2 for _, _, s in pts)
t0 = sum(t / s**2 for t, _, s in pts) / sw
sxx = sum((t - t0) ** 2 / s**2 for t, _, s in pts)
b = sum((t - t0) * v / s**2 for t, v, s in pts) / sxx
a = sum(v / s**2 for _, v, s in pts) / sw
chi2 = sum(((v - a - b * (t - t0)) / s) ** 2 for t, v, s in pts)
scale = math.sqrt(max(1.0, chi2 / (len(pts) - 2)))
t = tr["trend"]
assert abs(t["slope_per_day"] - b) < 1e-12 and abs(t["sigma_slope_per_day"] - scale / math.sqrt(sxx)) < 1e-12, (t, b)
assert t["creep"] and abs(t["slope_per_sortie"] - 0.0015) < 3 * t["sigma_slope_per_day"] * 2, t
assert t["crossing_sortie"] is not None and t["crossing_sortie"] > 8, t  # 0.02 deg is reached later
assert tr["detectable_creep_per_sortie"]["within_10"] > tr["detectable_creep_per_sortie"]["within_30"] > 0, tr
print(f"history trend ok: {b * 2:+.5f} deg per sortie (truth +0.00150), statistic {t['statistic']:.1f}, "
      f"tolerance at sortie {t['crossing_sortie']:.1f}")
PY
# The report of the last closed sortie shows the seven before and itself, with the creep.
last=$(python3 -c "import json,sys; print(sorted(r['sortie_id'] for r in json.load(open(sys.argv[1])) if r['closed'])[-1])" "$dir/list.json")
"$calmon" report "$dir/logs/lidar-h/$last" -o "$dir/report.html" --db "$db" >/dev/null
python3 - "$dir/report.html" <<'PY'
import re, sys
h = open(sys.argv[1]).read()
svg = re.search(r'<svg[^>]*id="hist-0".*?</svg>', h, re.S).group(0)
assert svg.count('class="hpt"') == 6 and svg.count('class="hthis"') == 1, "six earlier sorties and this one"
assert 'class="trend creep"' in svg and "CREEP" in h
PY

if [ -n "${CALMON_TEST_POSTGRESQL_URL:-}" ]; then
  url=$CALMON_TEST_POSTGRESQL_URL
  "$calmon" history sync --db "$db" --to "$url" >"$dir/sync1.txt"
  grep -q ": 8 sorties stored, 0 updated, 0 already there" "$dir/sync1.txt" || fail "sync: $(cat "$dir/sync1.txt")"
  "$calmon" history sync --db "$db" --to "$url" >"$dir/sync2.txt"
  grep -q ": 0 sorties stored, 0 updated, 8 already there" "$dir/sync2.txt" || fail "sync twice: $(cat "$dir/sync2.txt")"
  "$calmon" history list --db "$url" --json >"$dir/list-pg.json"
  "$calmon" history trend boresight_roll --db "$url" --json >"$dir/trend-pg.json"
  cmp "$dir/list.json" "$dir/list-pg.json" || fail "PostgreSQL lists otherwise than SQLite"
  cmp "$dir/trend.json" "$dir/trend-pg.json" || fail "PostgreSQL's trend differs from SQLite's"
  # The daemon's sortie directories imported straight into the fleet server: all there already.
  "$calmon" history import "$dir/logs" --db "$url" >"$dir/import-pg.txt"
  grep -q ": 0 sorties stored, 0 updated, 8 already stored" "$dir/import-pg.txt" || fail "$(cat "$dir/import-pg.txt")"
  echo "history sync ok: SQLite and PostgreSQL answer alike"
else
  echo "history_cli: no PostgreSQL server (CALMON_TEST_POSTGRESQL_URL unset): sync not tested"
fi
# A database that is not there is not created by a reading command; a trend over a fleet database
# asks which sensor.
if "$calmon" history list --db "$dir/none.sqlite" 2>"$dir/none.txt"; then fail "listed a database that is not there"; fi
grep -q "no history database there" "$dir/none.txt" && [ ! -e "$dir/none.sqlite" ] || fail "$(cat "$dir/none.txt")"
cp -r "$dir/logs/lidar-h" "$dir/logs/lidar-k"  # a second aircraft's lidar with the same history
for f in "$dir"/logs/lidar-k/*/summary.json; do sed -i 's/"lidar-h"/"lidar-k"/' "$f"; done
"$calmon" history import "$dir/logs" --db "$db" >/dev/null
if "$calmon" history trend boresight_roll --db "$db" 2>"$dir/two.txt"; then fail "a trend over two sensors"; fi
grep -q "of 2 sensors (lidar-h, lidar-k): choose one with --sensor" "$dir/two.txt" || fail "$(cat "$dir/two.txt")"
"$calmon" history trend boresight_roll --db "$db" --sensor lidar-k --json >"$dir/trend-k.json"
python3 -c 'import json,sys; a=json.load(open(sys.argv[1])); b=json.load(open(sys.argv[2])); assert a["trend"]==b["trend"], (a["trend"], b["trend"])' "$dir/trend.json" "$dir/trend-k.json"
# A server that is not there: a clear error, exit 2, and no password shown.
if "$calmon" history list --db "postgresql://calmon:hunter2@127.0.0.1:1/none?connect_timeout=2" 2>"$dir/down.txt"; then
  fail "listed from a server that is not there"
fi
grep -q "cannot connect to the history database" "$dir/down.txt" || fail "$(cat "$dir/down.txt")"
! grep -q hunter2 "$dir/down.txt" || fail "the password was shown: $(cat "$dir/down.txt")"
echo "history_cli ok"
