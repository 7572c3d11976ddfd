# A local cemd cluster: a Zenoh router, a reward server, a learner and N actors on one compose
# network, from the image `cemd:local` (build it with deploy/compose/build.sh).
#
#   docker-compose -f deploy/compose/docker-compose.yml up -d --scale actor=3
#   CEMD_ENV=hopper CEMD_STEPS=200000 docker-compose -f deploy/compose/docker-compose.yml up -d
#   docker-compose -f deploy/compose/docker-compose.yml logs -f learner
#   docker-compose -f deploy/compose/docker-compose.yml down -v
#
# Settings from the environment: CEMD_RUN (run id, default `compose`), CEMD_ENV (task, default
# inverted-pendulum), CEMD_STEPS (env steps, default 20000), CEMD_VARIANT (cemd1..cemd4, default
# cemd4), CEMD_SEED (0), CEMD_DEMOS (default `experts`: the image's shipped expert of the task),
# CEMD_PORT (the router's port on 127.0.0.1, default 7447), CEMD_IMAGE (default cemd:local), and
# CEMD_SET: any other keys of `cemd up --print-config`, as `section.key=value` separated by spaces.
# The learner's run directory is on the `runs` volume (/runs/<run>); the run is finished when the
# learner exits with status 0 (its summary.json is then in the volume). Every service restarts on
# failure: a killed actor comes back (with a new id, its broken episode dropped by the reward
# server), a killed learner resumes from its checkpoint.
version: "3.7"

x-cemd: &cemd
  image: ${CEMD_IMAGE:-cemd:local}
  networks: [cemd]
  restart: on-failure
  init: true
  # The kernel gives up on a TCP connection whose data goes unacknowledged after about 13 s (5
  # retransmissions), not 15 min (15): about when Zenoh's 10 s lease does. A peer cut off the
  # network with its send buffer full otherwise keeps a write blocked for 15 min, and the TLS link
  # cannot close until it returns, so the session stays registered under the peer's id and the
  # peer, back on the network, cannot reconnect until then (zenoh issue #1886).
  sysctls:
    net.ipv4.tcp_retries2: 5
  # Settings for every service at once (`cemd node` applies them before its flags), e.g.
  # CEMD_SET="learner.batch_size=128 reward.alpha=5" docker-compose ... up
  environment:
    CEMD_SET: ${CEMD_SET:-}

services:
  router:
    <<: *cemd
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["127.0.0.1:${CEMD_PORT:-7447}:7447"]

  reward-server:
    <<: *cemd
    depends_on: [router]
    command: ["node", "reward-server", "--connect", "tcp/router:7447",
      "--run", "${CEMD_RUN:-compose}", "--env", "${CEMD_ENV:-inverted-pendulum}",
      "--demos", "${CEMD_DEMOS:-experts}", "--steps", "${CEMD_STEPS:-20000}",
      "--variant", "${CEMD_VARIANT:-cemd4}", "--seed", "${CEMD_SEED:-0}",
      "--run-dir", "/runs/${CEMD_RUN:-compose}"]

  learner:
    <<: *cemd
    depends_on: [router]
    volumes: ["runs:/runs"]
    command: ["node", "learner", "--connect", "tcp/router:7447",
      "--run", "${CEMD_RUN:-compose}", "--env", "${CEMD_ENV:-inverted-pendulum}",
      "--demos", "${CEMD_DEMOS:-experts}", "--steps", "${CEMD_STEPS:-20000}",
      "--variant", "${CEMD_VARIANT:-cemd4}", "--seed", "${CEMD_SEED:-0}",
      "--run-dir", "/runs/${CEMD_RUN:-compose}"]

  # `--scale actor=N`; each replica's id comes from its container's host name (`--actor-id auto`).
  actor:
    <<: *cemd
    depends_on: [router]
    command: ["node", "actor", "--actor-id", "auto", "--connect", "tcp/router:7447",
      "--run", "${CEMD_RUN:-compose}", "--env", "${CEMD_ENV:-inverted-pendulum}",
      "--demos", "${CEMD_DEMOS:-experts}", "--steps", "${CEMD_STEPS:-20000}",
      "--variant", "${CEMD_VARIANT:-cemd4}", "--seed", "${CEMD_SEED:-0}",
      "--run-dir", "/runs/${CEMD_RUN:-compose}"]

volumes:
  runs:

networks:
  cemd:
