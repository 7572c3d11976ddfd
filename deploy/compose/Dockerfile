# The cemd runtime image: the release binaries (cemd, cemd-actor, cemd-reward-server,
# cemd-learner) and the shipped experts' demonstrations, nothing else. Built by build.sh from a
# staged context (binaries built on the host, Debian 12 / glibc 2.36).
#
# BASE: a Debian 12 root filesystem. build.sh makes `cemd-base:bookworm` with debootstrap and
# `docker import`, which needs no image registry; with a registry, `--build-arg
# BASE=debian:bookworm-slim` gives the same system.
ARG BASE=cemd-base:bookworm
FROM ${BASE}
COPY bin/ /usr/local/bin/
COPY experts/ /opt/cemd/experts/
# Run directories (a volume in docker-compose.yml).
RUN mkdir -p /runs
WORKDIR /opt/cemd
ENV CEMD_NO_PROGRESS=1 RUST_LOG=warn,cemd=info
# The router's port (zenoh over tcp or tls).
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/cemd"]
CMD ["--help"]
