#!/usr/bin/env bash
# Makes a fleet certificate authority and one certificate per node, for Zenoh's mutual TLS
# (fleet.zenoh.tls in the node configs). Each certificate's common name is the node's name: the
# access-control files (ops/config/acl-*.json5) name nodes by it, so a robot's certificate must
# carry its robot.id.
#
#   ops/tls/make-certs.sh DIR cloud robot-1 robot-2
#
# writes DIR/ca.pem (give it to every node as root_ca_certificate), DIR/ca.key (keep it
# offline: whoever holds it can join the fleet), and DIR/NAME.pem + DIR/NAME.key per node. An
# existing CA in DIR is reused, so later robots join the same fleet. Certificates name
# localhost and 127.0.0.1; set SAN (e.g. SAN="DNS:cloud.example.org,IP:10.0.0.5") for others.
# Needs the openssl command line (Debian: openssl).
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 DIR NAME [NAME...]   (e.g. $0 certs cloud robot-1 robot-2)" >&2
    exit 2
fi
dir=$1
shift
days=${DAYS:-825}
san=${SAN:-DNS:localhost,IP:127.0.0.1}
mkdir -p "$dir"
umask 077

if [ ! -f "$dir/ca.pem" ]; then
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$dir/ca.key"
    openssl req -x509 -new -key "$dir/ca.key" -sha256 -days "$days" -subj "/CN=planloc fleet CA" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out "$dir/ca.pem"
    echo "made $dir/ca.pem"
fi
for name in "$@"; do
    case $name in
        *[!A-Za-z0-9_.-]*) echo "node name $name: use A-Z a-z 0-9 _ - . only" >&2; exit 2 ;;
    esac
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$dir/$name.key"
    openssl req -new -key "$dir/$name.key" -subj "/CN=$name" -out "$dir/$name.csr"
    # Both server and client use: a peer listens and connects.
    printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" \
        "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$san" > "$dir/$name.ext"
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -sha256 -days "$days" -extfile "$dir/$name.ext" -out "$dir/$name.pem" 2>/dev/null
    rm -f "$dir/$name.csr" "$dir/$name.ext"
    echo "made $dir/$name.pem (CN=$name)"
done
chmod 644 "$dir"/*.pem
