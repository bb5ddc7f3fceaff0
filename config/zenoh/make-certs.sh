#!/bin/sh
# A test CA and the router's TLS certificate (ECDSA P-256), for config/zenoh/router.json5.
#   config/zenoh/make-certs.sh [DIR] [SAN]
# DIR defaults to config/zenoh/certs (git-ignored: private keys are never committed);
# SAN defaults to "IP:127.0.0.1,DNS:localhost,DNS:zenoh" (zenoh: the router service of docker-compose.yml)
# -- give the router's real address in a lab,
# e.g. "IP:192.168.1.20,DNS:groundstation". Clients verify it (verify_name_on_connect).
set -eu
dir=${1:-config/zenoh/certs}
san=${2:-IP:127.0.0.1,DNS:localhost,DNS:zenoh}
mkdir -p "$dir"
umask 077
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 365 \
  -subj "/CN=blimp zenoh CA" -keyout "$dir/ca.key" -out "$dir/ca.pem" 2>/dev/null
openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=blimp-router" \
  -keyout "$dir/router.key" -out "$dir/router.csr" 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n' \
  "$san" > "$dir/router.ext"
openssl x509 -req -in "$dir/router.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial -days 365 \
  -extfile "$dir/router.ext" -out "$dir/router.pem" 2>/dev/null
rm -f "$dir/router.csr" "$dir/router.ext" "$dir/ca.srl"
chmod 644 "$dir/ca.pem" "$dir/router.pem"
echo "certificates in $dir: ca.pem (give to every client), router.pem + router.key (router only), ca.key (keep offline)"
