#!/usr/bin/env bash
# Step 1, on the CA machine (offline: no network, ideally a laptop kept for this or a live USB):
# make the lab's certificate authority. ca-key.pem never leaves this machine; ca.pem (public) goes
# to every machine of the lab.
#
#   ./make-ca.sh ~/dyret-ca            # writes ~/dyret-ca/ca.pem and ~/dyret-ca/ca-key.pem
#   DAYS=1825 ./make-ca.sh ~/dyret-ca  # validity (default 1825 days)
set -euo pipefail
dir="${1:?usage: make-ca.sh CA_DIR   (run on the offline CA machine)}"
days="${DAYS:-1825}"
command -v openssl >/dev/null || { echo "make-ca.sh: openssl is not installed" >&2; exit 1; }
if [[ -e "$dir/ca-key.pem" || -e "$dir/ca.pem" ]]; then
    echo "make-ca.sh: $dir already holds a CA; nothing changed (remove it yourself to start again)" >&2
    exit 1
fi
umask 077
mkdir -p "$dir"
# ECDSA P-256 in PKCS#8, what rustls (zenoh's TLS) accepts
openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$dir/ca-key.pem" 2>/dev/null
openssl req -x509 -new -key "$dir/ca-key.pem" -sha256 -days "$days" -subj "/O=dyret lab/CN=dyret lab CA" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$dir/ca.pem"
chmod 644 "$dir/ca.pem"
echo "CA written to $dir: ca.pem (give it to every machine), ca-key.pem (keep it here, offline)"
