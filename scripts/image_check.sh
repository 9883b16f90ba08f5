#!/usr/bin/env bash
# Runs the image `make image` built and asks it what `make run` asks the binary
# (`make image-check`): the container builds the default map from the twin mounted
# read-only, turns healthy, answers 200 on /readyz, and answers the demo query (a twin scan
# under fog that the map holds) with match true at 07/000100. Prints each step's wall time;
# removes the container and its data volume after, whatever happened.
#
# Usage: scripts/image_check.sh TWIN FOG_SCAN   (IMAGE=name overrides "itdnet", PORT 18080)
set -euo pipefail
cd "$(dirname "$0")/.."

TWIN=$(realpath "$1")
FOG_SCAN=$2
IMAGE=${IMAGE:-itdnet}
PORT=${PORT:-18080}
NAME=itdnet-check-$$
VOLUME=$NAME-data
source scripts/podman_limits.sh
URL=http://127.0.0.1:$PORT

cleanup() {
    podman rm -f "$NAME" >/dev/null 2>&1 || true
    podman volume rm -f "$VOLUME" >/dev/null 2>&1 || true
}
trap cleanup EXIT
step() { printf '%-58s %6.1f s\n' "$1" "$(echo "$(date +%s.%N) - $2" | bc)"; }

start=$(date +%s.%N)
podman run -d --name "$NAME" "${ULIMITS[@]}" -p "127.0.0.1:$PORT:8080" \
    -v "$VOLUME:/var/lib/itdnet" -v "$TWIN:/twin:ro" \
    -e ITDNET_SEED_DATASET=/twin -e ITDNET_SEED_SEQ=07 "$IMAGE:latest" >/dev/null
until curl -sf "$URL/readyz" >/dev/null; do
    if [ "$(podman inspect -f '{{.State.Running}}' "$NAME")" != true ]; then
        podman logs "$NAME" >&2
        echo "the container stopped before it was ready" >&2
        exit 1
    fi
    sleep 1
done
step "started, default map built, /readyz 200" "$start"

t=$(date +%s.%N)
until [ "$(podman inspect -f '{{.State.Health.Status}}' "$NAME")" = healthy ]; do
    podman healthcheck run "$NAME" >/dev/null 2>&1 || sleep 1
done
step "the image's HEALTHCHECK says healthy" "$t"

t=$(date +%s.%N)
KEY=$(podman exec "$NAME" itdnet keys create --data /var/lib/itdnet --name check --scope write)
answer=$(curl -sf -X POST -H "Authorization: Bearer $KEY" -H "Content-Type: application/octet-stream" \
    --data-binary "@$FOG_SCAN" "$URL/v1/maps/kitti-07/query?k=3")
step "a key, and the fog query answered" "$t"
echo "$answer"
python3 - "$answer" <<'EOF'
import json, sys
answer = json.loads(sys.argv[1])
top = answer["places"][0]["frame_id"]
assert answer["match"] is True and top == "07/000100", f"expected a match at 07/000100, got {top}, match {answer['match']}"
print(f"match true at {top}")
EOF

t=$(date +%s.%N)
podman stop -t 30 "$NAME" >/dev/null
step "stopped (SIGTERM: drained, maps snapshotted)" "$t"
step "in all" "$start"
