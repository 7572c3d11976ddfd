#!/usr/bin/env bash
# Certificates, passwords and rendered Zenoh configs for the secured cluster:
#   deploy/compose/certs.sh OUTDIR        (docker-compose.secure.yml expects deploy/compose/certs)
# Writes, with openssl:
#   OUTDIR/ca.pem                          the certificate authority (its key: ca-key.pem)
#   OUTDIR/router.pem, router-key.pem      SANs router, localhost, 127.0.0.1
#   OUTDIR/<role>.pem, <role>-key.pem      learner, reward-server, actor, monitor (CN = role)
#   OUTDIR/usrpwd.txt                      the router's dictionary: role:random password
#   OUTDIR/zenoh/<role>.json5, router.json5  the services' configs (paths inside the containers)
#   OUTDIR/monitor.json5                   a monitor on this host (tls/localhost:7447)
#   OUTDIR/local/*.json5                   the same roles on loopback for
#                                          `cemd up --zenoh-config OUTDIR/local`
# from the templates in deploy/compose/zenoh/. Rerunning makes everything anew.
set -euo pipefail
out="${1:?usage: certs.sh OUTDIR}"
here="$(cd "$(dirname "$0")" && pwd)"
templates="$here/zenoh"
mkdir -p "$out/zenoh" "$out/local"
out="$(cd "$out" && pwd)"
roles=(learner reward-server actor monitor)
days=825

cd "$out"
umask 077
openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -subj "/CN=cemd cluster CA" \
    -keyout ca-key.pem -out ca.pem \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null

leaf() { # leaf NAME CN [SAN]
    local name="$1" cn="$2" san="${3:-}"
    local ext
    ext="$(mktemp)"
    {
        echo "basicConstraints=CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        echo "extendedKeyUsage=serverAuth,clientAuth"
        [[ -n "$san" ]] && echo "subjectAltName=$san"
    } >"$ext"
    openssl req -newkey rsa:2048 -nodes -subj "/CN=$cn" -keyout "$name-key.pem" -out "$name.csr" 2>/dev/null
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" \
        -extfile "$ext" -out "$name.pem" 2>/dev/null
    rm -f "$name.csr" "$ext"
}
leaf router router "DNS:router,DNS:localhost,IP:127.0.0.1"
: >usrpwd.txt
declare -A password
for role in "${roles[@]}"; do
    leaf "$role" "$role"
    password[$role]="$(openssl rand -hex 16)"
    echo "$role:${password[$role]}" >>usrpwd.txt
done
rm -f ca.srl
# Keys, passwords and the configs holding them stay the owner's (the containers run as root).
chmod 644 ./*.pem
chmod 600 ./*-key.pem usrpwd.txt

render() { # render TEMPLATE CERTS ROLE ROUTER LISTEN > FILE
    sed -e "s|@CERTS@|$2|g" -e "s|@ROLE@|$3|g" -e "s|@PASSWORD@|${password[$3]:-}|g" \
        -e "s|@ROUTER@|$4|g" -e "s|@LISTEN@|$5|g" "$1"
}
render "$templates/router.json5" /etc/cemd router "" tls/0.0.0.0:7447 >zenoh/router.json5
render "$templates/router.json5" "$out" router "" tls/127.0.0.1:7447 >local/router.json5
for role in learner reward-server actor; do
    render "$templates/client.json5" /etc/cemd "$role" tls/router:7447 "" >"zenoh/$role.json5"
    render "$templates/client.json5" "$out" "$role" tls/127.0.0.1:7447 "" >"local/$role.json5"
done
render "$templates/monitor.json5" "$out" monitor "" "" >monitor.json5
echo "certs.sh: CA, 5 certificates, passwords and configs in $out"
