#!/usr/bin/env bash
# Installs every Debian 12 package calmon needs to build, test and run.
# Idempotent: packages already present are not fetched again.
set -euo pipefail
packages=(
  build-essential cmake pkg-config python3
  libeigen3-dev
  libboost-dev libboost-program-options-dev
  libspdlog-dev libfmt-dev
  libtomlplusplus-dev
  nlohmann-json3-dev
  libcli11-dev
  libfccp-dev
  libgeographiclib-dev
  cyclonedds-dev cyclonedds-tools
  libsystemd-dev
  libsqlite3-dev libpq-dev sqlite3  # the history database (calmon history): SQLite and PostgreSQL clients
  postgresql                    # a throwaway server for the PostgreSQL tests (tests/with_postgresql.sh)
  libgtest-dev libgmock-dev libbenchmark-dev
  clang-14 libclang-rt-14-dev   # sanitizer build and libFuzzer harnesses (tools/test-sanitizers.sh)
  openssl                       # the DDS Security test PKI (deploy/security/make-pki.sh)
  help2man                      # the man pages of the four programs, from their --help
  adduser                       # the package's postinst creates the calmon user with it (tests/deb_package.sh)
  chromium fonts-dejavu-core    # renders the HTML sortie report in a real browser (tests/report_browser.sh)
  tzdata                        # leap seconds (leap-seconds.list): a CARIS cast's UTC time as GPS time
  qemu-user                     # runs the kernels' AVX2 and generic clones on emulated CPUs (tests/kernel_clones.sh)
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "deploy/install-deps.sh: all ${#packages[@]} packages present"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
echo "deploy/install-deps.sh: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
