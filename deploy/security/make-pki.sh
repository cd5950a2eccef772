#!/usr/bin/env bash
# Makes a DDS Security PKI for calmon in OUT_DIR: a CA (identity and permissions), one
# certificate per role, the governance document and one permissions document per role, signed
# by the CA (S/MIME, as DDS Security 1.1 requires), and a Cyclone DDS configuration per role.
#   deploy/security/make-pki.sh OUT_DIR [TOPIC_PREFIX] [DOMAIN]
# Roles and what each may do (deploy/security/permissions.xml.in):
#   calmond   subscribe INS and returns; publish estimates, alerts, health
#   ins       publish INS solutions
#   lidar     publish return batches
#   replay    publish INS and returns (calmon-publish: recordings, the simulator)
#   console   subscribe estimates, alerts, health
# For a test bench or a trial. For an aircraft, keep the CA key offline, give each device its own
# key made on the device, and make the certificates valid for the installation's life only.
set -euo pipefail
out=${1:?usage: make-pki.sh OUT_DIR [TOPIC_PREFIX] [DOMAIN]}
prefix=${2:-calmon}
domain=${3:-0}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
out=$(cd "$out" && pwd)
umask 077
days=3650
plugins=$(dirname "$(dpkg -L libddsc0debian 2>/dev/null | grep 'libdds_security_auth.so$' | head -1)")
[ -n "$plugins" ] && [ -d "$plugins" ] || { echo "make-pki.sh: Cyclone DDS security plugins not found (package libddsc0debian)" >&2; exit 1; }

# The CA (one for identities and permissions: a small installation).
if [ ! -f "$out/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -days "$days" \
    -keyout "$out/ca.key" -out "$out/ca.pem" -subj "/O=calmon/CN=calmon test CA" 2>/dev/null
fi

sign() {  # IN OUT: S/MIME signature by the CA
  openssl smime -sign -in "$1" -text -out "$2" -signer "$out/ca.pem" -inkey "$out/ca.key"
}

not_before=$(date -u +%Y-%m-%dT%H:%M:%S -d '-1 day')
not_after=$(date -u +%Y-%m-%dT%H:%M:%S -d "+$days days")
sed -e "s/@DOMAIN@/$domain/g" "$here/governance.xml.in" >"$out/governance.xml"
sign "$out/governance.xml" "$out/governance.p7s"

for role in calmond ins lidar replay console; do
  if [ ! -f "$out/$role.key" ]; then
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
      -keyout "$out/$role.key" -out "$out/$role.csr" -subj "/O=calmon/CN=$role" 2>/dev/null
    openssl x509 -req -in "$out/$role.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial -days "$days" \
      -sha256 -out "$out/$role.pem" 2>/dev/null
    rm -f "$out/$role.csr"
  fi
  python3 - "$here/permissions.xml.in" "$role" "$prefix" "$domain" "$not_before" "$not_after" >"$out/permissions-$role.xml" <<'PY'
import sys
template, role, prefix, domain, nb, na = sys.argv[1:]
grants = {
    "calmond": (["estimate", "alert", "health"], ["ins", "returns"]),
    "ins": (["ins"], []),
    "lidar": (["returns"], []),
    "replay": (["ins", "returns"], []),
    "console": ([], ["estimate", "alert", "health"]),
}
pub, sub = grants[role]
def topics(names):
    return "".join(f"<topic>{prefix}/{n}</topic>" for n in names)
rules = ""
if pub:
    rules += f"<publish><topics>{topics(pub)}</topics></publish>"
if sub:
    rules += f"<subscribe><topics>{topics(sub)}</topics></subscribe>"
text = open(template).read()
for k, v in {"@ROLE@": role, "@DOMAIN@": domain, "@NOT_BEFORE@": nb, "@NOT_AFTER@": na, "@RULES@": rules}.items():
    text = text.replace(k, v)
print(text, end="")
PY
  sign "$out/permissions-$role.xml" "$out/permissions-$role.p7s"
  cat >"$out/cyclonedds-$role.xml" <<XML
<?xml version="1.0" encoding="UTF-8"?>
<!-- DDS Security for the $role role; combine with a network configuration:
     CYCLONEDDS_URI="file:///etc/calmon/cyclonedds.xml,file://$out/cyclonedds-$role.xml" -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <Security>
      <Authentication>
        <Library path="$plugins/libdds_security_auth.so" initFunction="init_authentication" finalizeFunction="finalize_authentication"/>
        <IdentityCA>file:$out/ca.pem</IdentityCA>
        <IdentityCertificate>file:$out/$role.pem</IdentityCertificate>
        <PrivateKey>file:$out/$role.key</PrivateKey>
      </Authentication>
      <AccessControl>
        <Library path="$plugins/libdds_security_ac.so" initFunction="init_access_control" finalizeFunction="finalize_access_control"/>
        <PermissionsCA>file:$out/ca.pem</PermissionsCA>
        <Governance>file:$out/governance.p7s</Governance>
        <Permissions>file:$out/permissions-$role.p7s</Permissions>
      </AccessControl>
      <Cryptographic>
        <Library path="$plugins/libdds_security_crypto.so" initFunction="init_crypto" finalizeFunction="finalize_crypto"/>
      </Cryptographic>
    </Security>
  </Domain>
</CycloneDDS>
XML
done
chmod 644 "$out"/*.pem "$out"/*.p7s "$out"/*.xml
echo "make-pki.sh: CA, governance and calmond/ins/lidar/replay/console identities in $out (topics $prefix/*, domain $domain)"
