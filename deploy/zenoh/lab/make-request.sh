#!/usr/bin/env bash
# Step 2, on each lab machine, once per identity it runs: make its private key here and a
# certificate signing request (CSR) for the CA. Only NAME.csr leaves the machine (USB stick,
# scp to the CA machine's operator...); NAME-key.pem stays here, readable by its owner only.
#
#   ./make-request.sh sim-7 /etc/dyret/zenoh        # a simulation machine: agent id sim-7
#   ./make-request.sh robot-1 /etc/dyret/zenoh      # the robot PC: its agent...
#   ./make-request.sh router /etc/dyret/zenoh       # ...and its router
#   ./make-request.sh optimizer ~/.config/dyret     # the workstation (and operator, viewer)
#
# NAME is the certificate's Common Name, the identity the router's access control sees: an
# agent id (then the agent must run with --id NAME), or optimizer | operator | viewer | router.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
name="${1:?usage: make-request.sh NAME [DIR]   (NAME: an agent id, optimizer, operator, viewer or router)}"
dir="${2:-.}"
command -v openssl >/dev/null || { echo "make-request.sh: openssl is not installed" >&2; exit 1; }
python3 "$here/../make-acl.py" check-id --role-ok "$name" || exit 1
if [[ -e "$dir/$name-key.pem" ]]; then
    echo "make-request.sh: $dir/$name-key.pem exists; nothing changed (remove it to make a new key)" >&2
    exit 1
fi
umask 077
mkdir -p "$dir"
openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$dir/$name-key.pem" 2>/dev/null
openssl req -new -key "$dir/$name-key.pem" -subj "/O=dyret lab/CN=$name" -out "$dir/$name.csr"
chmod 644 "$dir/$name.csr"
echo "key $dir/$name-key.pem (stays on this machine); request $dir/$name.csr: take it to the CA machine"
