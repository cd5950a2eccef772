#!/usr/bin/env bash
# calmon simulate | calmon calibrate --json through files: the seed's two lines, 10/15/20 degrees.
set -euo pipefail
calmon=$1
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$calmon" simulate --scenario seed-two-lines --seed 5 --out "$dir" >/dev/null
"$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/returns.csv" --json >"$dir/out.json"
python3 - "$dir/out.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["status"] == "ok", r["status"]
truth = {"boresight_roll": 10.0, "boresight_pitch": 15.0, "boresight_yaw": 20.0}
for k, v in truth.items():
    p = r["parameters"][k]
    assert p["unit"] == "deg"
    # 4 sigma: a single seeded run, honest sigma (tests/test_adjustment checks the spread).
    assert abs(p["value"] - v) < 4 * p["sigma"], (k, p)
for key in ("sigma0_squared", "returns_used", "returns_rejected", "iterations", "correlation",
            "unobservable", "tpu_horizontal_m", "tpu_vertical_m"):
    assert key in r, key
assert r["returns_used"] > 1800
# Work counted honestly: every linearisation pass, at least one per step plus the two initial ones.
assert r["passes"] >= r["iterations"] + 2 and r["seconds_per_pass"] > 0, (r["passes"], r["iterations"])
print("cli round trip ok")
PY
# A bad file is an error with file and line, and exit status 2.
printf 'time_s,range_m,scan_azimuth_deg,flags\n1,x,0,1\n' >"$dir/bad.csv"
if "$calmon" calibrate --ins "$dir/ins.csv" --returns "$dir/bad.csv" 2>"$dir/err"; then exit 1; fi
grep -q "bad.csv:2: column 'range_m'" "$dir/err"
