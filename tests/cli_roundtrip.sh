#!/usr/bin/env bash
# calmon simulate | calmon calibrate --json through files: the seed's two lines, 10/15/20 degrees.
set -euo pipefail
calmon=$1
calmond=${2:-}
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
# Work counted honestly: the initial surfaces' pass and one for every step tried but a last one
# taken without its pass (a step tried is an iteration); the honest sums' bound within its limit.
assert r["passes"] >= r["iterations"] and r["seconds_per_pass"] > 0, (r["passes"], r["iterations"])
assert 0.0 <= r["covariance_gain_error"] <= 5e-3, r["covariance_gain_error"]
# Each pass timed: as many times as passes, each positive, adding up to the whole adjustment's
# time (passes x seconds_per_pass, within 5 %).
ps = r["pass_seconds"]
assert len(ps) == r["passes"] and all(t > 0 for t in ps), ps
assert abs(sum(ps) - r["seconds_per_pass"] * r["passes"]) <= 0.05 * sum(ps) + 1e-3, (ps, r["seconds_per_pass"])
assert r["streamed"] is False  # a small file is held in memory under --streaming auto
print("cli round trip ok")
PY
# Streamed (returns.csv and ins.csv read again on every pass, SBET too): the same result to the
# last digit of the JSON, only the timing differs.
"$calmon" simulate --scenario seed-one-line --pulse-rate-hz 2000 --sbet --out "$dir/st" >/dev/null
for ins in "--ins $dir/st/ins.csv" "--sbet $dir/st/ins.sbet"; do
  # shellcheck disable=SC2086
  "$calmon" calibrate --config "$dir/st/calmon.toml" $ins --returns "$dir/st/returns.csv" --json --streaming off >"$dir/st/off.json"
  # shellcheck disable=SC2086
  "$calmon" calibrate --config "$dir/st/calmon.toml" $ins --returns "$dir/st/returns.csv" --json --streaming on >"$dir/st/on.json"
  # shellcheck disable=SC2086
  "$calmon" calibrate --config "$dir/st/calmon.toml" $ins --returns "$dir/st/returns.csv" --json --streaming on \
    --no-scratch --threads 1 >"$dir/st/parse.json"
  python3 - "$dir/st/off.json" "$dir/st/on.json" "$dir/st/parse.json" "$ins" <<'PY'
import json, sys
a, b, c = (json.load(open(f)) for f in sys.argv[1:4])
sbet = sys.argv[4].startswith("--sbet")
assert a["streamed"] is False and b["streamed"] is True and c["streamed"] is True
assert b["streaming"]["scratch"]["used"] is True and b["streaming"]["scratch"]["bytes"] > 0, b["streaming"]
assert c["streaming"]["scratch"]["used"] is False and c["streaming"]["threads"] == 1, c["streaming"]
# ins.csv is parsed once too (104 bytes a solution); an SBET is read as it is on every pass.
ins_copy = b["streaming"]["ins_scratch"]
if sbet:
    assert ins_copy["used"] is False and "SBET" in ins_copy["problem"], ins_copy
else:
    assert ins_copy["used"] is True and ins_copy["bytes"] > 0 and ins_copy["bytes"] % 104 == 0, ins_copy
assert c["streaming"]["ins_scratch"]["used"] is False and c["streaming"]["ins_scratch"]["problem"] == "--no-scratch"
assert a["status"] == "ok", a["status"]
for other in (b, c):
    for k in a:
        if k not in ("seconds_per_pass", "pass_seconds", "streamed"):
            assert a[k] == other[k], (k, a[k], other[k])
print("streamed calibration (scratch copy, or parsing each pass on one thread) equals the in-memory one")
PY
done
# TMPDIR not a directory: both copies are given up with the reason and the CSVs parsed on every
# pass, the same result; with --no-scratch TMPDIR is not looked at.
"$calmon" calibrate --config "$dir/st/calmon.toml" --ins "$dir/st/ins.csv" --returns "$dir/st/returns.csv" --json \
  --streaming off >"$dir/st/off.json"
for opt in "" "--no-scratch"; do
  # shellcheck disable=SC2086
  TMPDIR="$dir/no-such-dir" "$calmon" calibrate --config "$dir/st/calmon.toml" --ins "$dir/st/ins.csv" \
    --returns "$dir/st/returns.csv" --json --streaming on $opt >"$dir/st/notmp.json"
  python3 - "$dir/st/off.json" "$dir/st/notmp.json" "$opt" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
for key in ("scratch", "ins_scratch"):
    copy = b["streaming"][key]
    assert copy["used"] is False, copy
    if sys.argv[3] == "":
        assert "cannot create a scratch file in" in copy["problem"] and "no-such-dir" in copy["problem"], copy
assert a["parameters"] == b["parameters"]
PY
done
echo "a TMPDIR that is not a directory gives up the scratch copies, not the calibration"
if "$calmon" calibrate --ins "$dir/st/ins.csv" --pings "$dir/st/returns.csv" --streaming on 2>"$dir/err"; then exit 1; fi
grep -q "streaming on reads returns.csv" "$dir/err" || { cat "$dir/err"; exit 1; }
# The seed's multibeam proof of concept through files: pings.csv, sensor.model = multibeam_fan.
"$calmon" simulate --scenario seed-multibeam --seed 3 --out "$dir/mb" >/dev/null
grep -q "multibeam_fan" "$dir/mb/calmon.toml"
"$calmon" calibrate --config "$dir/mb/calmon.toml" --ins "$dir/mb/ins.csv" --pings "$dir/mb/pings.csv" --json >"$dir/mb.json"
python3 - "$dir/mb.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["status"] == "ok", r["status"]
assert r["returns_used"] > 6000, r["returns_used"]
truth = {"boresight_roll": 5.0, "boresight_pitch": 10.0, "boresight_yaw": 15.0}
for k, v in truth.items():
    p = r["parameters"][k]
    # 4 honest sigmas (the Monte Carlo in test_adjustment checks the spread); an unobservable
    # parameter still has a finite sigma here, or null when undetermined.
    if p["sigma"] is not None:
        assert abs(p["value"] - v) < 4 * p["sigma"], (k, p)
    assert "sigma_formal" in p and "sigma_ins_slow" in p
assert r["noise_model"]["ins_weighting"] in ("independent", "shared per INS interval")
print("multibeam round trip ok")
PY
# --from-s/--to-s select a stretch as a file cut to it would: the same estimate, exactly; and
# --keep-every 2 uses half the returns.
python3 - "$dir" <<'PY'
import sys
from decimal import Decimal
d = sys.argv[1]
rows = open(d + "/returns.csv").read().splitlines()
t = [Decimal(r.split(",")[0]) for r in rows[1:]]  # exact, as calmon reads them
lo, hi = t[len(t) // 4], t[3 * len(t) // 4]  # by row: the lines have a gap between them
open(d + "/window.txt", "w").write("%s %s\n" % (lo, hi))
with open(d + "/cut.csv", "w") as f:
    f.write(rows[0] + "\n")
    for r, x in zip(rows[1:], t):
        if lo <= x <= hi: f.write(r + "\n")
PY
read -r lo hi <"$dir/window.txt"
"$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/returns.csv" --from-s "$lo" --to-s "$hi" --json >"$dir/win.json"
"$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/cut.csv" --json >"$dir/cut.json"
"$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/returns.csv" --keep-every 2 --json >"$dir/half.json"
python3 - "$dir/win.json" "$dir/cut.json" "$dir/out.json" "$dir/half.json" <<'PY'
import json, sys
win, cut, full, half = (json.load(open(f)) for f in sys.argv[1:])
assert win["returns_used"] == cut["returns_used"] and win["returns_used"] < full["returns_used"], (win["returns_used"], cut["returns_used"])
for k, p in win["parameters"].items():
    # The INS is cut to the window plus a margin: interpolation of the same solutions, the same numbers.
    assert p["value"] == cut["parameters"][k]["value"] and p["sigma"] == cut["parameters"][k]["sigma"], (k, p, cut["parameters"][k])
r = half["returns_used"] / full["returns_used"]
assert 0.45 < r < 0.55, r
print("time window and decimation ok")
PY
# Progress on a terminal (a pty from script(1)), none into a pipe or a file.
if command -v script >/dev/null; then
  script -qec "$calmon calibrate --config $dir/calmon.toml --ins $dir/ins.csv --returns $dir/returns.csv" /dev/null >"$dir/tty.out"
  tr '\r' '\n' <"$dir/tty.out" | grep -q "reading returns.csv: .*rows/s, 100 %" || { echo "no reading progress on a terminal"; exit 1; }
  tr '\r' '\n' <"$dir/tty.out" | grep -q "adjusting .* returns: .* passes" || { echo "no adjustment progress on a terminal"; exit 1; }
  "$calmon" calibrate --config "$dir/calmon.toml" --ins "$dir/ins.csv" --returns "$dir/returns.csv" >/dev/null 2>"$dir/pipe.err"
  ! grep -q "rows/s" "$dir/pipe.err" || { echo "progress written to a pipe"; exit 1; }
  echo "progress ok"
fi
# Nothing observable is exit 3 with the reason, not 0: pitch alone from a fan over a flat floor.
python3 - "$dir/mb/calmon.toml" "$dir/pitch-only.toml" <<'PY'
import re, sys
t = open(sys.argv[1]).read()
for p in ("boresight_roll", "boresight_yaw"):
    t = re.sub(r"(\[parameters\.%s\]\s*\nestimate = )true" % p, r"\1false", t)
assert t.count("estimate = false") >= 2, t
open(sys.argv[2], "w").write(t)
PY
set +e
"$calmon" calibrate --config "$dir/pitch-only.toml" --ins "$dir/mb/ins.csv" --pings "$dir/mb/pings.csv" --json >"$dir/p.json" 2>"$dir/err"
status=$?
set -e
[ "$status" -eq 3 ] || { echo "pitch-only calibrate exited $status, expected 3"; cat "$dir/err"; exit 1; }
grep -q "no parameter is observable" "$dir/err"
python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); assert r["unobservable"], r' "$dir/p.json"
# Travel times through a layered profile, with the steering sound speed fitted: none was simulated,
# so the fit must find zero within 3 of its sigma.
"$calmon" simulate --scenario multibeam-svp --seed 4 --out "$dir/svp" >/dev/null
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/svp.csv" --fit-sound-speed --json >"$dir/svp.json"
python3 - "$dir/svp.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
s = r["steering_sound_speed"]
assert s["observable"], s
assert 0 < s["sigma_mps"] < 0.5 and abs(s["error_mps"]) < 3 * s["sigma_mps"], s
p = r["parameters"]["boresight_roll"]
assert abs(p["value"] - 5.0) < 4 * p["sigma"], p
print("sound-speed fit ok:", s)
PY
# The same profile as a CARIS SVP file (one cast, CRLF line ends as CARIS writes them), and as
# the second cast of a day's file of two: the same parameters and steering fit as svp.csv, to the
# last digit of the JSON. The day's file without a choice is refused (exit 2, both casts listed).
{
  printf '[SVP_VERSION_2]\r\nsvp.svp\r\nSection 2024-100 12:00:00 45:00:00 -64:00:00\r\n'
  tail -n +2 "$dir/svp/svp.csv" | tr ',' ' ' | sed 's/$/\r/'
} >"$dir/svp/svp.svp"
{
  printf '[SVP_VERSION_2]\r\nday.svp\r\nSection 2024-100 08:00:00 45:00:00 -64:00:00\r\n0 1500\r\n50 1490\r\n'
  tail -n +3 "$dir/svp/svp.svp"
} >"$dir/svp/day.svp"
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/svp.svp" --fit-sound-speed --json >"$dir/svp_caris.json"
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/day.svp" --svp-cast 2 --fit-sound-speed --json >"$dir/svp_cast2.json"
python3 - "$dir/svp.json" "$dir/svp_caris.json" "$dir/svp_cast2.json" <<'PY'
import json, sys
a, *others = (json.load(open(f)) for f in sys.argv[1:])
for f, b in zip(sys.argv[2:], others):
    assert a["parameters"] == b["parameters"] and a["steering_sound_speed"] == b["steering_sound_speed"], f
print("CARIS SVP ok (one cast, and cast 2 of two)")
PY
set +e
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/day.svp" --json >/dev/null 2>"$dir/err"
status=$?
set -e
[ "$status" -eq 2 ] || { echo "two casts dated 38 days before the pings: exit $status, not 2"; cat "$dir/err"; exit 1; }
grep -q "day.svp: its 2 casts are dated (GPS .*) are more than a week from all of them: are their times GPS seconds since 1980-01-06? Choose the cast with --svp-cast K" "$dir/err"
# Casts dated around the pings (GPS time_s = UTC + 18 s): the profile of svp.csv ten minutes
# before the line, a wrong one a second after it. Previous in time, every ping takes the first:
# the parameters of svp.csv to the last digit; nearest in time, every ping is nearer the second
# (its midpoint lies before the line), and the parameters move.
python3 - "$dir/svp/pings.csv" "$dir/svp/svp.csv" "$dir/svp/dated.svp" <<'PY'
import csv, datetime, sys
times = [float(r["time_s"]) for r in csv.DictReader(open(sys.argv[1]))]
def section(gps_s):
    utc = datetime.datetime(1980, 1, 6, tzinfo=datetime.timezone.utc) + datetime.timedelta(seconds=gps_s - 18)
    return utc.strftime("Section %Y-%j %H:%M:%S 45:00:00 -64:00:00")
rows = [l.strip().replace(",", " ") for l in open(sys.argv[2]).readlines()[1:]]
with open(sys.argv[3], "w") as f:
    f.write("[SVP_VERSION_2]\ndated.svp\n" + section(round(min(times)) - 600) + "\n" + "\n".join(rows) + "\n")
    f.write(section(round(max(times)) + 1) + "\n0 1500\n50 1490\n")
PY
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/dated.svp" --fit-sound-speed --json >"$dir/svp_dated.json" 2>"$dir/err"
grep -q "dated.svp: 2 casts, each ping refracted through the previous in time:" "$dir/err"
"$calmon" calibrate --config "$dir/svp/calmon.toml" --ins "$dir/svp/ins.csv" --pings "$dir/svp/pings.csv" \
  --svp "$dir/svp/dated.svp" --svp-select nearest --json >"$dir/svp_nearest.json" 2>"$dir/err"
python3 - "$dir/svp.json" "$dir/svp_dated.json" "$dir/svp_nearest.json" <<'PY'
import json, sys
a, prev, near = (json.load(open(f)) for f in sys.argv[1:])
assert a["parameters"] == prev["parameters"], "previous in time: not svp.csv's parameters"
beams = lambda j: [c["beams"] for c in j["sound_speed_casts"]["casts"]]
assert prev["sound_speed_casts"]["selection"] == "previous_in_time" and beams(prev)[1] == 0 < beams(prev)[0], prev["sound_speed_casts"]
assert near["sound_speed_casts"]["selection"] == "nearest_in_time" and beams(near)[0] == 0 < beams(near)[1], near["sound_speed_casts"]
assert near["parameters"]["boresight_roll"]["value"] != a["parameters"]["boresight_roll"]["value"]
print("CARIS casts by time ok:", beams(prev), beams(near))
PY
if "$calmon" calibrate --config "$dir/mb/calmon.toml" --ins "$dir/mb/ins.csv" --pings "$dir/mb/pings.csv" --fit-sound-speed 2>"$dir/err"; then exit 1; fi
grep -q "needs two-way travel times" "$dir/err"
# pings.csv needs the fan model; --returns and --pings exclude each other.
if "$calmon" calibrate --ins "$dir/mb/ins.csv" --pings "$dir/mb/pings.csv" 2>"$dir/err"; then exit 1; fi
grep -q "multibeam_fan" "$dir/err"
# A bad file is an error with file and line, and exit status 2.
printf 'time_s,range_m,scan_azimuth_deg,flags\n1,x,0,1\n' >"$dir/bad.csv"
if "$calmon" calibrate --ins "$dir/ins.csv" --returns "$dir/bad.csv" 2>"$dir/err"; then exit 1; fi
grep -q "bad.csv:2: column 'range_m'" "$dir/err"
# A real broken SBET (PDAL's badfile.sbet, tests/data/real): refused with the file and its size,
# exit status 2 (the stream a replay reads refuses it before its first record: test_replay).
real=$(cd "$(dirname "$0")" && pwd)/data/real
set +e
"$calmon" calibrate --config "$dir/calmon.toml" --sbet "$real/pdal-badfile.sbet" --returns "$dir/returns.csv" 2>"$dir/err"
status=$?
set -e
[ "$status" -eq 2 ] || { echo "bad SBET: exit $status, not 2"; cat "$dir/err"; exit 1; }
grep -q "pdal-badfile.sbet: 271 bytes is not a whole number of 136-byte SBET records (1 and 135 bytes over)" "$dir/err"
# --check-config prints the warnings start-up would log (on stderr), and still exits 0.
# LAS input: the returns as georeferenced points (LAS 1.4, format 6, UTM) give the estimate of
# returns.csv; calmon's own writer (no independent LAS writer is packaged for Debian 12).
"$calmon" simulate --scenario seed-two-lines --seed 5 --las --out "$dir/las" >/dev/null
"$calmon" calibrate --config "$dir/las/calmon.toml" --ins "$dir/las/ins.csv" --las "$dir/las/returns.las" --json >"$dir/las.json"
"$calmon" calibrate --config "$dir/las/calmon.toml" --ins "$dir/las/ins.csv" --returns "$dir/las/returns.csv" --json >"$dir/csv.json"
python3 - "$dir/las.json" "$dir/csv.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
assert a["returns_used"] + a["returns_rejected"] == b["returns_used"] + b["returns_rejected"], (a["returns_used"], b["returns_used"])
for name, p in b["parameters"].items():
    q = a["parameters"][name]
    # LAS keeps 0.5 mm and 60 ns: the estimate moves by far less than its sigma.
    assert abs(q["value"] - p["value"]) < 0.02 * p["sigma"], (name, q["value"], p["value"], p["sigma"])
print("las ok")
PY
# calmon assess: a production line's trajectory alone; two realizations of a 1 m sea.
"$calmon" simulate --scenario production --duration-s 90 --pulse-rate-hz 1000 --seed 2 --out "$dir/as" >/dev/null
"$calmon" assess --ins "$dir/as/ins.csv" --pulse-rate-hz 2000 --realizations 2 --json -o "$dir/as/assess.html" >"$dir/as.json"
python3 - "$dir/as.json" "$dir/as/assess.html" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
html = open(sys.argv[2]).read()
assert set(j["parameters"]) == {"boresight_roll", "boresight_pitch", "boresight_yaw"}, j["parameters"]
for name, p in j["parameters"].items():
    assert 0.5 < p["judged_share"] <= 1.0, (name, p)           # a dynamic production line decides all three
    assert 0 < p["sigma_median"] < p["observability_bound"], (name, p)
    assert 'aria-label="%s: predicted sigma' % name in html, name
assert j["missed"] == 0 and j["assumptions"]["realizations"] == 2
assert abs(j["pulses"] - 2 * 2000 * j["trajectory"]["duration_s"]) < 2 * 2000 * 3, (j["pulses"], j["trajectory"])
assert len(j["windows"]) >= 85 and j["stretches"][0]["judged"] == [], j["stretches"][:1]  # the window fills first
assert 'id="assess-track"' in html and "<script" not in html
print("assess ok:", {k: round(v["judged_share"], 2) for k, v in j["parameters"].items()})
PY
# Ten seconds of trajectory cannot decide anything: exit 3, said in the table.
t0=$(awk -F, 'NR == 2 { print $1 }' "$dir/as/ins.csv")
set +e
"$calmon" assess --ins "$dir/as/ins.csv" --pulse-rate-hz 2000 --realizations 1 --to-s "$(python3 -c "print($t0 + 10)")" >"$dir/as.txt"
status=$?
set -e
[ "$status" -eq 3 ] || { echo "calmon assess exited $status on 10 s of trajectory, expected 3"; cat "$dir/as.txt"; exit 1; }
grep -q "nothing judged" "$dir/as.txt"
# A real SBET of two records 5 ms apart (PDAL's, tests/data/real): its own span is reported, from
# its first record's time, not the block that holds it; nothing judged, exit 3.
set +e
"$calmon" assess --sbet "$real/pdal-2-points.sbet" --json >"$dir/as_real.json"
status=$?
set -e
[ "$status" -eq 3 ] || { echo "calmon assess exited $status on a 5 ms SBET, expected 3"; exit 1; }
python3 - "$dir/as_real.json" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))["trajectory"]
# The records' times of week (pdal-2-points.expected.csv), to the microsecond the JSON keeps.
assert abs(t["start_time_s"] - 151631.00283607095) < 1e-6 and abs(t["end_time_s"] - 151631.00783186406) < 1e-6, t
assert abs(t["duration_s"] - 0.004995793) < 1e-6, t
PY

if [ -n "$calmond" ]; then
  printf '[parameters.boresight_pitch]\nsigma_deg = 0.5\ntolerance_deg = 0.005\n' >"$dir/wide.toml"
  "$calmond" --check-config -c "$dir/wide.toml" >"$dir/eff.toml" 2>"$dir/err"
  grep -q "warning: boresight_pitch: reference sigma 0.5 deg exceeds its tolerance 0.005 deg" "$dir/err"
  grep -q "^tolerance_deg = 0.005$" "$dir/eff.toml"
  echo "check-config warnings ok"
  # A Cyclone file naming an interface this machine lacks: said once, exit 78 (not restarted).
  printf '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="calmon-nosuch1"/></Interfaces></General></Domain></CycloneDDS>' >"$dir/lan.xml"
  set +e
  CYCLONEDDS_URI="file://$dir/lan.xml" "$calmond" --run-for-s 1 --log-dir "$dir/dlogs" >"$dir/d.out" 2>&1
  status=$?
  set -e
  [ "$status" -eq 78 ] || { echo "calmond exited $status on a missing interface, expected 78"; cat "$dir/d.out"; exit 1; }
  grep -q "names the network interface 'calmon-nosuch1', which this machine does not have" "$dir/d.out"
  echo "missing interface ok"
fi
