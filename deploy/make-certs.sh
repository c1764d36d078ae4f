#!/usr/bin/env bash
# Certificates for a test cell: one CA and one certificate per router host, for Zenoh's TLS
# links between hosts (docs/services.md "TLS between hosts"). For a real cell use your own PKI
# the same way: a CA every router trusts, and a certificate per host whose subject alternative
# names hold the address or name other routers connect to.
#
#   deploy/make-certs.sh OUT_DIR NAME=ADDRESS [NAME=ADDRESS ...]
#   deploy/make-certs.sh var/cell/certs control=10.0.0.1 skills=10.0.0.2 trainer=10.0.0.3
#
# writes OUT_DIR/ca.pem (and ca.key, keep it private), OUT_DIR/NAME.pem and OUT_DIR/NAME.key.
# ADDRESS is an IPv4/IPv6 address or a DNS name. Keys are EC P-256; certificates last 825 days.
set -euo pipefail
if [ $# -lt 2 ]; then
  sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
fi
command -v openssl >/dev/null || { echo "make-certs.sh needs openssl (apt-get install openssl)" >&2; exit 1; }
out=$1; shift
mkdir -p "$out"
umask 077
if [ ! -f "$out/ca.pem" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 825 \
    -subj "/CN=rsds test cell CA" -keyout "$out/ca.key" -out "$out/ca.pem" 2>/dev/null
fi
for item in "$@"; do
  name=${item%%=*}; addr=${item#*=}
  if [ -z "$name" ] || [ "$name" = "$item" ] || [ -z "$addr" ]; then
    echo "make-certs.sh: expected NAME=ADDRESS, got '$item'" >&2; exit 2
  fi
  if [[ $addr =~ ^[0-9.]+$ || $addr == *:* ]]; then san="IP:$addr"; else san="DNS:$addr"; fi
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$name" \
    -keyout "$out/$name.key" -out "$out/$name.csr" 2>/dev/null
  printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" > "$out/$name.ext"
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -days 825 -extfile "$out/$name.ext" -out "$out/$name.pem" 2>/dev/null
  rm -f "$out/$name.csr" "$out/$name.ext"
  echo "$out/$name.pem ($san)"
done
chmod 644 "$out"/*.pem
