#!/bin/sh
# Make a lab CA and the device's TLS certificate (SAN: localhost, 127.0.0.1 and the host names given).
# Usage: config/zenoh/make-certs.sh OUT_DIR [DNS_NAME|IP]...   (needs openssl; nothing is downloaded)
set -eu
out=${1:?usage: make-certs.sh OUT_DIR [DNS_NAME|IP]...}; shift
mkdir -p "$out"
san="DNS:localhost,IP:127.0.0.1"
for name in "$@"; do
  case "$name" in *[!0-9.]*) san="$san,DNS:$name" ;; *) san="$san,IP:$name" ;; esac
done
openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=rvc-bt lab CA" \
  -keyout "$out/ca-key.pem" -out "$out/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=rvc-bt robot device" \
  -keyout "$out/device-key.pem" -out "$out/device.csr" 2>/dev/null
printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n" \
  "$san" > "$out/device.ext"
openssl x509 -req -in "$out/device.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial \
  -days 365 -extfile "$out/device.ext" -out "$out/device-cert.pem" 2>/dev/null
rm -f "$out/device.csr" "$out/device.ext"
chmod 600 "$out/ca-key.pem" "$out/device-key.pem"
echo "$out: ca.pem device-cert.pem device-key.pem (SAN $san)"
