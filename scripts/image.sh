#!/usr/bin/env bash
# Builds the service's container image with podman, without an image registry (`make image`):
#
# 1. the base, localhost/itdnet-base:bookworm, is Debian bookworm from Debian's packages
#    (debootstrap, minbase, with the runtime libraries and curl for the health check),
#    imported with `podman import`; built once, kept after;
# 2. the build context (out/image/context) holds what the Dockerfile copies: the release
#    binary built on this machine (Debian bookworm too, so the same glibc), the ONNX Runtime
#    library of the Python environment's onnxruntime-openvino wheel, and the graphs of onnx/;
# 3. `podman build` of the Dockerfile, tagged itdnet:VERSION and itdnet:latest.
#
# Usage: scripts/image.sh   (after `make build`; IMAGE=name overrides "itdnet")
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE=${IMAGE:-itdnet}
BASE=localhost/itdnet-base:bookworm
WORK=out/image
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
source scripts/podman_limits.sh

[ -x target/release/itdnet ] || { echo "no target/release/itdnet: run make build first" >&2; exit 1; }

if ! podman image exists "$BASE"; then
    echo "base: debootstrap bookworm (minbase) from $MIRROR"
    rm -rf "$WORK/rootfs"
    mkdir -p "$WORK"
    debootstrap --variant=minbase --include=libopenblas0,liblapack3,libgomp1,curl,ca-certificates \
        bookworm "$WORK/rootfs" "$MIRROR"
    rm -rf "$WORK"/rootfs/var/lib/apt/lists/* "$WORK"/rootfs/var/cache/apt/archives/*.deb
    tar -C "$WORK/rootfs" --numeric-owner -c . | podman import --message "debootstrap bookworm minbase" - "$BASE"
    rm -rf "$WORK/rootfs"
fi

echo "context: the binary, ONNX Runtime, the graphs"
CONTEXT=$WORK/context
rm -rf "$CONTEXT"
mkdir -p "$CONTEXT/onnxruntime"
cp target/release/itdnet "$CONTEXT/"
cp -a .venv/lib/python3*/site-packages/onnxruntime/capi/*.so* "$CONTEXT/onnxruntime/"
cp -a onnx "$CONTEXT/onnx"

VERSION=$(target/release/itdnet --version | awk '{print $2}')
# Docker's format keeps the HEALTHCHECK (the OCI format has none).
podman build --format docker "${ULIMITS[@]}" --build-arg "BASE=$BASE" \
    -t "$IMAGE:$VERSION" -t "$IMAGE:latest" -f Dockerfile "$CONTEXT"
podman image ls "$IMAGE"
