# Sourced by the scripts that render the twin and its weather: the itdnet binary (built
# when missing), and whether a step finished. Each command writes its record first and
# completes it last, so an interrupted step is done again rather than scored as a subset.

ITDNET=target/release/itdnet
[ -x "$ITDNET" ] || cargo build --release

# simulated DIR SEQ...: each SEQ was last written by a simulation into DIR that finished (the
# last block of DIR/simulation.txt naming the sequence ends in `complete = N scans`).
simulated() {
    local dir=$1 seq
    shift
    for seq in "$@"; do
        awk -v want="sequence $seq = " 'BEGIN { RS = "" }
            index($0, want) { found = /(^|\n)complete = / }
            END { exit !found }' "$dir/simulation.txt" 2>/dev/null || return 1
    done
}

# degraded RUN_DIR...: `itdnet weather` (or `weather-twin`) finished every RUN_DIR over all
# its frames: its weather.json is complete, which is written last, and not of --tiny's.
degraded() {
    local run
    for run in "$@"; do
        grep -qs '"complete": true' "$run/weather.json" || return 1
        grep -qs '"limit": null' "$run/weather.json" || return 1
    done
}
