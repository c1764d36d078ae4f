#!/usr/bin/env bash
# Secrets for a test cell (docs/services.md "Cells"): a random password for each identity of
# deploy/access_control.json5, the router's users.txt, one credentials file per identity, and,
# for a multi-host cell, TLS certificates by deploy/make-certs.sh.
#
#   deploy/make-cell.sh OUT                       one-host cell: OUT is its RSDS_CELL_DIR
#   deploy/make-cell.sh OUT NAME=ADDRESS ...      multi-host: OUT/NAME is host NAME's RSDS_CELL_DIR
#
# A host's folder holds users.txt (the router's dictionary), credentials/<identity>
# ("user:password", mode 600) and, multi-host, tls/ca.pem, tls/host.pem, tls/host.key. Copy to
# each real host only what runs there: its router's files and its processes' credentials.
set -euo pipefail
if [ $# -lt 1 ]; then sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; fi
command -v openssl >/dev/null || { echo "make-cell.sh needs openssl (apt-get install openssl)" >&2; exit 1; }
out=$1; shift
here=$(cd "$(dirname "$0")" && pwd)
identities="router skill_server sim trainer client"
umask 077
mkdir -p "$out"
users="$out/.users.txt"
: > "$users"
for id in $identities; do echo "$id:$(openssl rand -hex 16)" >> "$users"; done
fill() {  # fill DIR with users.txt and credentials/
  mkdir -p "$1/credentials"
  cp "$users" "$1/users.txt"
  while IFS= read -r line; do printf '%s\n' "$line" > "$1/credentials/${line%%:*}"; done < "$users"
}
if [ $# -eq 0 ]; then
  fill "$out"
  echo "one-host cell in $out (RSDS_CELL_DIR=$out)"
else
  "$here/make-certs.sh" "$out/certs" "$@" >/dev/null
  for item in "$@"; do
    name=${item%%=*}
    fill "$out/$name"
    mkdir -p "$out/$name/tls"
    cp "$out/certs/ca.pem" "$out/$name/tls/ca.pem"
    cp "$out/certs/$name.pem" "$out/$name/tls/host.pem"
    cp "$out/certs/$name.key" "$out/$name/tls/host.key"
    echo "host $name: RSDS_CELL_DIR=$out/$name"
  done
fi
rm -f "$users"
