# The cluster secured (an override of docker-compose.yml): the router listens on TLS only, with
# mutual TLS, a user/password dictionary and access control by role (zenoh/router.json5: only
# the learner may put or reply on cemd/*/policy; actors only put their transitions and metrics;
# a monitor only reads). Make the certificates and the rendered configs first:
#
#   deploy/compose/certs.sh deploy/compose/certs
#   docker-compose -f deploy/compose/docker-compose.yml -f deploy/compose/docker-compose.secure.yml up -d --scale actor=3
#   zenoh --mode client --config deploy/compose/certs/monitor.json5 subscribe -k 'cemd/**/metrics/**'
#
# CEMD_CERTS: the directory certs.sh wrote (default ./certs next to this file). Each service reads
# its role's config from /etc/cemd/zenoh/<role>.json5 (CEMD_ZENOH_DIR), which replaces the
# command line's --connect.
version: "3.7"

x-secure: &secure
  volumes: ["${CEMD_CERTS:-./certs}:/etc/cemd:ro"]
  environment:
    CEMD_ZENOH_DIR: /etc/cemd/zenoh

services:
  router:
    <<: *secure
    command: ["router", "--zenoh-config", "/etc/cemd/zenoh/router.json5"]
    # The access-control decisions (each denial names the identity, the message and the key).
    environment:
      RUST_LOG: ${CEMD_ROUTER_LOG:-warn,cemd=info,zenoh::net::routing::interceptor::access_control=trace}
  reward-server:
    <<: *secure
  learner:
    <<: *secure
    volumes: ["runs:/runs", "${CEMD_CERTS:-./certs}:/etc/cemd:ro"]
  actor:
    <<: *secure
