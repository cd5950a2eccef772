#!/usr/bin/env bash
# Runs a command against a throwaway PostgreSQL server: initdb in a temporary directory, the
# server on a free loopback TCP port, a database calmon_test, and CALMON_TEST_POSTGRESQL_URL
# exported; the server is stopped and the directory removed however the command ends.
# Debian's postgresql package provides the binaries (deploy/install-deps.sh installs it); without
# them the test is skipped (exit 77) with the reason. PostgreSQL refuses to run as root, so as
# root the server runs as the unprivileged user `nobody`.
#   tests/with_postgresql.sh [--or-without] COMMAND [ARGS...]
# --or-without: without the binaries, run COMMAND anyway (without the variable; it tests the rest).
set -euo pipefail
or_without=
if [ "${1:-}" = "--or-without" ]; then or_without=1; shift; fi
bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)
if [ -z "$bin" ] || [ ! -x "$bin/initdb" ] || [ ! -x "$bin/pg_ctl" ]; then
  if [ -n "$or_without" ]; then
    echo "no PostgreSQL server binaries (/usr/lib/postgresql/*/bin/initdb): running without a server"
    exec "$@"
  fi
  echo "SKIPPED: no PostgreSQL server binaries (/usr/lib/postgresql/*/bin/initdb): install Debian's postgresql" \
       "(deploy/install-deps.sh does)"
  exit 77
fi
dir=$(mktemp -d /tmp/calmon-pg.XXXXXX)
as=()
if [ "$(id -u)" -eq 0 ]; then
  chown nobody "$dir"
  as=(runuser -u nobody --)
fi
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
stop() {
  "${as[@]}" "$bin/pg_ctl" -D "$dir/data" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$dir"
}
trap stop EXIT
t0=$(date +%s.%N)
"${as[@]}" "$bin/initdb" -D "$dir/data" -A trust -U calmon -E UTF8 --locale=C --no-sync >"$dir/initdb.log" 2>&1 ||
  { cat "$dir/initdb.log"; exit 1; }
"${as[@]}" "$bin/pg_ctl" -D "$dir/data" -w -t 60 -l "$dir/server.log" \
  -o "-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$dir -c fsync=off -c full_page_writes=off" \
  start >/dev/null || { cat "$dir/server.log"; exit 1; }
"${as[@]}" "$bin/createdb" -h 127.0.0.1 -p "$port" -U calmon calmon_test
export CALMON_TEST_POSTGRESQL_URL="postgresql://calmon@127.0.0.1:$port/calmon_test"
echo "PostgreSQL $("$bin/postgres" --version | awk '{print $3}') on 127.0.0.1:$port, up in $(python3 -c "print(f'{$(date +%s.%N)-$t0:.1f}')") s"
"$@"
