#!/usr/bin/env bash
# A test certificate authority and TLS certificates for Zenoh links with mutual
# authentication (deploy/zenoh/router-tls.json5, client-tls.json5):
#
#   deploy/security/make-certs.sh DIR [ROUTER_NAME_OR_IP ...]
#
# writes DIR/ca.pem (and ca.key: keep it off the lab machines), DIR/router.pem and
# router.key for the router (valid for localhost, 127.0.0.1 and every ROUTER_NAME_OR_IP
# given, e.g. 192.168.10.10), and ROLE.pem / ROLE.key for each node role, whose common
# name is the role. P-256 keys, valid for 365 days. For a lab, not for the internet: use
# your site's CA if it has one.
set -euo pipefail
dir="${1:?usage: make-certs.sh DIR [ROUTER_NAME_OR_IP ...]}"
shift
mkdir -p "$dir"
umask 077
cd "$dir"
if [ -e ca.key ]; then
  echo "$dir/ca.key exists; remove the folder's keys first to make new ones" >&2
  exit 1
fi
days=365
openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
  -keyout ca.key -out ca.pem -subj "/CN=shapeservo test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null

sign() { # name subject_alt_names extended_key_usage
  local name="$1" san="$2" eku="$3"
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$name.key" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$eku" "$san" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
    -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}

san="DNS:localhost,IP:127.0.0.1"
for name in "$@"; do
  if [[ "$name" =~ ^[0-9.]+$ ]]; then san="$san,IP:$name"; else san="$san,DNS:$name"; fi
done
sign router "$san" "serverAuth,clientAuth"
for role in camera robot planner predictor operator viewer; do
  sign "$role" "DNS:$role" "clientAuth"
done
rm -f ca.srl
chmod 644 ./*.pem
echo "wrote $dir/ca.pem, router.pem/.key and {camera,robot,planner,predictor,operator,viewer}.pem/.key"
