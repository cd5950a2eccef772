#!/usr/bin/env bash
# The sortie report in a real browser: Debian's Chromium, headless, renders SORTIE_DIR/report.html
# (written by calmond at sortie close); the test checks that `calmon report` writes the same file
# from the logs, that the rendered DOM holds the plots (one per parameter, blocks, TPU, track) and
# that the screenshot shows them: pixels of the estimate line, the tolerance band, the drift
# marker, the blind stretch and the track's drift colour.
# Usage: report_browser.sh BUILD_DIR SORTIE_DIR OUT_DIR
set -euo pipefail
build=$1 sortie=$2 out=$3
mkdir -p "$out"
browser=$(command -v chromium || true)
if [ -z "$browser" ]; then
  echo "report_browser: chromium is not installed (deploy/install-deps.sh installs it)" >&2
  exit 1
fi
[ -s "$sortie/report.html" ] || { echo "report_browser: calmond wrote no $sortie/report.html" >&2; exit 1; }
"$build/tools/calmon" report "$sortie" -o "$out/report-again.html" --track "$out/track-again.geojson" >"$out/report.log"
cmp "$sortie/report.html" "$out/report-again.html"   # the daemon's and the tool's are one report
cmp "$sortie/track.geojson" "$out/track-again.geojson"
! grep -Eq '(src|href)="(https?:)?//' "$sortie/report.html"   # self-contained: nothing fetched

# Chromium wants a writable home and, as root, no sandbox; --virtual-time-budget lets layout finish.
export HOME="$out/home"
mkdir -p "$HOME"
flags=(--headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run --user-data-dir="$out/profile"
       --virtual-time-budget=5000)
timeout 120 "$browser" "${flags[@]}" --dump-dom "file://$sortie/report.html" >"$out/dom.html" 2>"$out/chromium-dom.log"
timeout 120 "$browser" "${flags[@]}" --window-size=1040,4600 --screenshot="$out/report.png" \
  "file://$sortie/report.html" >"$out/chromium.log" 2>&1
[ -s "$out/report.png" ]

python3 - "$out/dom.html" "$out/report.png" <<'PY'
import re, struct, sys, zlib
dom = open(sys.argv[1], encoding="utf-8").read()
# The browser parsed the page into the plots: three parameters, blocks, two TPU plots, the track.
for pid in ("param-0", "param-1", "param-2", "hist-0", "blocks", "tpu-v", "tpu-h", "track"):
    assert re.search(r'<svg[^>]*id="%s"' % pid, dom), pid
assert dom.count('class="est"') >= 3, "an estimate line per parameter"
assert 'class="hthis"' in dom, "this sortie marked in the history across sorties"
assert 'class="mk-drift"' in dom and 'class="mk-blind"' in dom, "drift and blind markers"
assert 'class="st-drift"' in dom and 'class="al-drift"' in dom, "the track's drift stretch and pin"
assert "DRIFT" in dom and "BLIND" in dom, "the alerts' messages"

def png_pixels(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and ctype in (2, 6) and interlace == 0, (depth, ctype, interlace)
            bpp = 3 if ctype == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride = zlib.decompress(idat), w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], (prev[i - bpp] if i >= bpp else 0)
            if f == 1: line[i] = (line[i] + a) & 255
            elif f == 2: line[i] = (line[i] + b) & 255
            elif f == 3: line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line)); prev = line
    return w, h, bpp, rows

w, h, bpp, rows = png_pixels(sys.argv[2])
def count(rgb, tol=12):
    n = 0
    for r in rows:
        for i in range(0, len(r), bpp):
            if abs(r[i] - rgb[0]) <= tol and abs(r[i + 1] - rgb[1]) <= tol and abs(r[i + 2] - rgb[2]) <= tol:
                n += 1
    return n
white = count((255, 255, 255), 0)
colours = {
    "estimate line #0d2c6b": ((13, 44, 107), 300),
    "drift red #c62828 (marker, track, text)": ((198, 40, 40), 200),
    "nominal track green #2e7d32": ((46, 125, 50), 100),
    "blocks used #66bb6a": ((102, 187, 106), 2000),
    "this sortie across sorties #ff6f00": ((255, 111, 0), 30),
    "tolerance band (green 18 % over white)": ((217, 239, 218), 2000),
    "blind stretch (purple 22 % over white)": ((230, 207, 236), 500),
}
found = {k: count(c) for k, (c, _) in colours.items()}
print(f"report_browser: {w}x{h} screenshot, {100 * (1 - white / (w * h)):.0f} % not white;",
      ", ".join(f"{k}: {v}" for k, v in found.items()))
assert white < 0.97 * w * h, "the page is blank"
for k, (c, least) in colours.items():
    assert found[k] >= least, (k, found[k], least)
PY
