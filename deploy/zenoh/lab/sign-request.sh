#!/usr/bin/env bash
# Step 3, on the CA machine: sign a request and write only the certificate, NAME.pem, to bring
# back to the machine that made the request (with ca.pem). Nothing secret leaves this machine.
# The CN of the request is checked (an agent id or a role); the certificate's uses are chosen here,
# not taken from the request.
#
#   ./sign-request.sh ~/dyret-ca sim-7.csr                     # writes sim-7.pem next to the request
#   ./sign-request.sh ~/dyret-ca sim-7.csr out/sim-7.pem
#   ROUTER_SAN="DNS:robot-pc.lab,IP:192.0.2.10" ./sign-request.sh ~/dyret-ca router.csr
#                       # the router: a server certificate for the names clients connect to
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
usage="usage: sign-request.sh CA_DIR NAME.csr [OUT.pem]"
ca="${1:?$usage}"
csr="${2:?$usage}"
days="${DAYS:-365}"
[[ -r "$ca/ca.pem" && -r "$ca/ca-key.pem" ]] || { echo "sign-request.sh: $ca has no ca.pem and ca-key.pem (make-ca.sh)" >&2; exit 1; }
openssl req -in "$csr" -noout -verify 2>/dev/null || { echo "sign-request.sh: $csr is not a valid signed request" >&2; exit 1; }
cn="$(openssl req -in "$csr" -noout -subject -nameopt multiline | sed -n 's/^ *commonName *= *//p')"
python3 "$here/../make-acl.py" check-id --role-ok "$cn" || exit 1
out="${3:-$(dirname "$csr")/$cn.pem}"
ext="$(mktemp)"
trap 'rm -f "$ext"' EXIT
if [[ "$cn" == router ]]; then
    [[ -n "${ROUTER_SAN:-}" ]] || { echo "sign-request.sh: a router certificate needs ROUTER_SAN, the names clients connect to, e.g. ROUTER_SAN=\"DNS:robot-pc.lab,IP:192.0.2.10\"" >&2; exit 1; }
    printf '%s\n' "basicConstraints=CA:FALSE" "keyUsage=critical,digitalSignature,keyEncipherment" \
        "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$ROUTER_SAN" > "$ext"
else
    printf '%s\n' "basicConstraints=CA:FALSE" "keyUsage=critical,digitalSignature,keyEncipherment" \
        "extendedKeyUsage=clientAuth" > "$ext"
fi
openssl x509 -req -in "$csr" -CA "$ca/ca.pem" -CAkey "$ca/ca-key.pem" -CAserial "$ca/ca.srl" -CAcreateserial \
    -days "$days" -sha256 -extfile "$ext" -out "$out" 2>/dev/null
chmod 644 "$out"
echo "signed $cn: $out (bring it and $ca/ca.pem back to the machine that made $csr)"
