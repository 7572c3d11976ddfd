#!/usr/bin/env bash
# Builds the cemd runtime image `cemd:local` from this checkout, with no image registry:
#   deploy/compose/build.sh                      # release build, base image, runtime image
#   CEMD_SKIP_CARGO=1 deploy/compose/build.sh    # reuse target/release (CI: the tests built it)
#   CEMD_BIN_DIR=DIR                             # where the release binaries are (target/release)
#   CEMD_BASE=debian:bookworm-slim deploy/compose/build.sh   # where a registry is reachable
# The base `cemd-base:bookworm` is a minimal Debian 12 made by debootstrap (Debian's packages are
# reachable here) and imported with `docker import`; it is built once and reused.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
base="${CEMD_BASE:-cemd-base:bookworm}"
image="${CEMD_IMAGE:-cemd:local}"
bindir="${CEMD_BIN_DIR:-target/release}"

if [[ -z "${CEMD_SKIP_CARGO:-}" ]]; then
    cargo build --release -p cemd -p cemd-actor -p cemd-reward-server -p cemd-learner
fi

if [[ "$base" == "cemd-base:bookworm" ]] && ! docker image inspect "$base" >/dev/null 2>&1; then
    command -v debootstrap >/dev/null || {
        echo "build.sh: debootstrap is needed for the base image (apt-get install debootstrap)" >&2
        exit 1
    }
    rootfs="$(mktemp -d)"
    trap 'rm -rf "$rootfs"' EXIT
    echo "== debootstrap bookworm (minbase) into $rootfs"
    debootstrap --variant=minbase bookworm "$rootfs" >"$rootfs.log" 2>&1 || {
        tail -n 20 "$rootfs.log" >&2
        exit 1
    }
    # Nothing the runtime needs: apt's caches and docs.
    rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/usr/share/doc "$rootfs"/usr/share/man
    tar -C "$rootfs" -c . | docker import - "$base" >/dev/null
    rm -f "$rootfs.log"
    echo "== imported $base"
fi

context="$(mktemp -d)"
trap 'rm -rf "$context"' EXIT
mkdir -p "$context/bin" "$context/experts"
for b in cemd cemd-actor cemd-reward-server cemd-learner; do
    cp "$bindir/$b" "$context/bin/"
done
for dir in experts/*/; do
    task="$(basename "$dir")"
    if [[ -f "$dir/demos.npz" ]]; then
        mkdir -p "$context/experts/$task"
        cp "$dir/demos.npz" "$dir/card.json" "$context/experts/$task/" 2>/dev/null || cp "$dir/demos.npz" "$context/experts/$task/"
    fi
done
cp deploy/compose/Dockerfile "$context/"
docker build -q --build-arg "BASE=$base" -t "$image" "$context" >/dev/null
echo "== built $image (base $base)"
