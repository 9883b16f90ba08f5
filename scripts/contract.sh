#!/usr/bin/env bash
# The contract exact: schemathesis (all its checks, api/schemathesis.toml) against the real
# server, run on a fresh data folder with the shipped graphs. `make test` runs the short
# form: a fixed seed, 30 examples per operation. More: scripts/contract.sh BIN 500.
#
#   scripts/contract.sh [BIN (target/debug/itdnet)] [EXAMPLES (30)]   SEED=N for another seed
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/debug/itdnet}
examples=${2:-30}
seed=${SEED:-20261224}
data=$(mktemp -d)
pid=
trap '[ -n "$pid" ] && kill "$pid" 2>/dev/null; [ -n "$pid" ] && wait "$pid" 2>/dev/null; rm -rf "$data"' EXIT

key=$("$bin" keys create --data "$data" --name contract --scope write)
"$bin" serve --addr 127.0.0.1:0 --data "$data" --models onnx --provider cpu \
    >"$data/stdout" 2>"$data/server.log" &
pid=$!
url=
for _ in $(seq 600); do
    url=$(sed -n 's/^listening on //p' "$data/stdout")
    [ -n "$url" ] && curl -sf "$url/readyz" >/dev/null && break
    kill -0 "$pid" 2>/dev/null || { echo "the server exited:"; cat "$data/server.log"; exit 1; }
    sleep 0.2
done
[ -n "$url" ] || { echo "the server did not become ready:"; cat "$data/server.log"; exit 1; }

# One worker: with two, hypothesis parses lambdas' source in both threads at once, which
# CPython 3.11 can fail with "AST constructor recursion depth mismatch" (seen once here).
.venv/bin/schemathesis --config-file api/schemathesis.toml run api/openapi.yaml \
    --url "$url" --header "Authorization: Bearer $key" --checks all \
    --max-examples "$examples" --seed "$seed" --workers 1
