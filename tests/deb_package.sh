#!/usr/bin/env bash
# The Debian package: built with cpack from this build, it depends on adduser (postinst creates
# the calmon user with it) and tzdata (leap seconds), carries prerm/postrm, the copyright file and the four man pages.
# As root on a machine without calmon installed, it is also installed, removed (the sortie logs
# and the user stay) and purged (both go), and the machine is left as it was.
set -euo pipefail
build=$1
dir=$(mktemp -d)
installed=0
cleanup() {
  if [ "$installed" = 1 ]; then dpkg --purge calmon >/dev/null 2>&1 || true; fi
  rm -rf "$dir"
}
trap cleanup EXIT
# On a failure after the install, what dpkg said and the state the checks saw (seen once in a
# local run and not again in the next two: this shows why, next time).
fail() {
  echo "FAIL: $*"
  if [ "$installed" = 1 ]; then
    tail -n 40 "$dir/dpkg.log" 2>/dev/null || true
    echo "calmon user: $(getent passwd calmon || echo none); /var/log/calmon: $(ls -A /var/log/calmon 2>&1 | tr '\n' ' ')"
    echo "dpkg status: $(dpkg-query -W -f='${Status}' calmon 2>&1)"
  fi
  exit 1
}
(cd "$build" && cpack -G DEB -B "$dir" >"$dir/cpack.log" 2>&1) || { cat "$dir/cpack.log"; fail "cpack failed"; }
deb=$(ls "$dir"/*.deb | head -1)
[ -f "$deb" ] || fail "no .deb"
dpkg-deb -f "$deb" Depends | grep -q "adduser" || fail "Depends lacks adduser: $(dpkg-deb -f "$deb" Depends)"
dpkg-deb -f "$deb" Depends | grep -q "tzdata" || fail "Depends lacks tzdata (the leap seconds of CARIS casts): $(dpkg-deb -f "$deb" Depends)"
dpkg-deb -e "$deb" "$dir/control"
for s in postinst prerm postrm conffiles; do [ -f "$dir/control/$s" ] || fail "no $s in the package"; done
dpkg-deb -c "$deb" >"$dir/files"
for f in ./usr/share/doc/calmon/copyright ./usr/share/man/man1/calmon.1 ./usr/share/man/man1/calmon-publish.1 \
         ./usr/share/man/man1/calmon-console.1 ./usr/share/man/man8/calmond.8 ./usr/sbin/calmond \
         ./usr/lib/systemd/system/calmond.service ./etc/calmon/calmon.toml; do
  grep -q " $f\$" "$dir/files" || fail "$f is not in the package"
done
echo "package contents ok: $(basename "$deb")"

if [ "$(id -u)" -ne 0 ] || dpkg -s calmon >/dev/null 2>&1 || getent passwd calmon >/dev/null; then
  echo "not installing it here (not root, or calmon or its user already present)"
  exit 0
fi
installed=1
dpkg -i "$deb" >"$dir/dpkg.log" 2>&1 || { cat "$dir/dpkg.log"; fail "dpkg -i failed (missing dependencies?)"; }
getent passwd calmon >/dev/null || fail "postinst did not create the calmon user"
[ -d /var/log/calmon ] || fail "postinst did not create /var/log/calmon"
touch /var/log/calmon/sortie-kept
/usr/bin/calmon --version | grep -q "calmon" || fail "the installed calmon does not run"
dpkg -r calmon >>"$dir/dpkg.log" 2>&1 || fail "dpkg -r failed"
[ -f /var/log/calmon/sortie-kept ] || fail "a plain remove deleted the sortie logs"
getent passwd calmon >/dev/null || fail "a plain remove deleted the calmon user"
dpkg --purge calmon >>"$dir/dpkg.log" 2>&1 || fail "dpkg --purge failed"
installed=0
[ ! -e /var/log/calmon ] || fail "purge left /var/log/calmon"
! getent passwd calmon >/dev/null || fail "purge left the calmon user"
echo "install, remove (logs and user kept) and purge (both gone) ok"
