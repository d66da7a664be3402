#!/usr/bin/env bash
# Make the credentials of the loopback example: a CA, the router's certificate and one client
# certificate per identity, all written next to this script (or into $1). The identities are the
# roles optimizer, operator, viewer and one per agent, whose CN is its agent id (robot-1 sim-1 sim-2,
# or the ids in $AGENTS).
#
#   ./make-credentials.sh            # writes deploy/zenoh/dev/credentials/...
#   ./make-credentials.sh /tmp/x     # writes /tmp/x/...   (the tests do this)
#   FORCE=1 ./make-credentials.sh    # replace existing credentials
#   AGENTS="robot-1 sim-1 sim-2 sim-3" ./make-credentials.sh   # more agents (then regenerate the
#                                    # router's rules: ../make-acl.py router router.json5 --agents ...)
#   ROUTER_SAN="DNS:localhost,IP:127.0.0.1,IP:192.0.2.10" ./make-credentials.sh ~/creds
#                                    # a router certificate also valid for a lab address
#
# Why mutual TLS: the router learns each session's identity from the Common Name of its client
# certificate (CN=optimizer, CN=sim-1...), and the access-control rules in router.json5 are written
# against those names; a session without a certificate signed by this CA never gets past the TLS
# handshake (S1). The password files are a second factor for deployments that also use zenoh's
# user/password authentication (see ../router.json5); the dev configs do not need them.
#
# These are development credentials: keys are unencrypted and the CA key stays next to them.
# Never commit them (.gitignore) and never use them on a lab network: for a lab, see
# ../lab/ (the CA key stays on an offline machine; each machine makes its own key).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="${1:-$here/credentials}"
read -r -a agents <<< "${AGENTS:-robot-1 sim-1 sim-2}"
for id in "${agents[@]}"; do  # one definition of an agent id: make-acl.py's (the bus's slugs)
    python3 "$here/../make-acl.py" check-id "$id" || exit 1
done
roles=("${agents[@]}" optimizer operator viewer)
days="${DAYS:-365}"
router_san="${ROUTER_SAN:-DNS:localhost,IP:127.0.0.1}"  # names clients verify (verify_name_on_connect)

command -v openssl >/dev/null || { echo "make-credentials.sh: openssl is not installed" >&2; exit 1; }
if [[ -e "$out/ca.pem" && -z "${FORCE:-}" ]]; then
    echo "make-credentials.sh: $out already holds credentials (FORCE=1 to replace them)" >&2
    exit 1
fi
mkdir -p "$out"
umask 077  # private keys and passwords readable by their owner only
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

key() {  # ECDSA P-256 in PKCS#8: fast to make, and what rustls (zenoh's TLS) accepts
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

# --- the certificate authority -------------------------------------------------------------
key "$out/ca-key.pem"
openssl req -x509 -new -key "$out/ca-key.pem" -sha256 -days "$days" -subj "/O=dyret dev/CN=dyret dev CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"

sign() {  # sign <name> <CN> <extensions file>
    key "$out/$1-key.pem"
    openssl req -new -key "$out/$1-key.pem" -subj "/O=dyret dev/CN=$2" -out "$tmp/$1.csr"
    openssl x509 -req -in "$tmp/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial \
        -CAserial "$tmp/ca.srl" -days "$days" -sha256 -extfile "$3" -out "$out/$1.pem" 2>/dev/null
}

# --- the router: a server certificate for the loopback names clients connect to -----------
cat > "$tmp/server.ext" <<EXT
basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$router_san
EXT
sign router router "$tmp/server.ext"

# --- one client certificate per identity (the CN is what access control sees) ------------
cat > "$tmp/client.ext" <<EXT
basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=clientAuth
EXT
: > "$out/users.txt"
for role in "${roles[@]}"; do
    sign "$role" "$role" "$tmp/client.ext"
    pw="$(openssl rand -hex 16)"
    printf '%s\n' "$pw" > "$out/$role.password"
    printf '%s:%s\n' "$role" "$pw" >> "$out/users.txt"  # zenoh's usrpwd dictionary format
done

# The CA and certificates are public; let group/others read them (keys stay 0600).
chmod 644 "$out"/*.pem
chmod 600 "$out"/*-key.pem
echo "credentials written to $out: ca.pem, router.pem, ${roles[*]} (each <name>.pem, <name>-key.pem, <name>.password), users.txt"
