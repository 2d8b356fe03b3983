#!/usr/bin/env bash
# One-command demo: the slave and master stations as two separate processes over Zenoh on
# loopback, simulated robots with the paper's parameters, the simulated operator running the
# W task in `tmi` mode. Writes MCAP recordings and JSON summaries to $OUT and prints both
# stations' summaries at the end.
#
#   scripts/demo.sh                 # ~62 s: alignment, then one full W at 2 cm/s
#   DURATION=20 scripts/demo.sh     # shorter
#   CONTROLLER=yoshikawa scripts/demo.sh  # tmi | yoshikawa | rehab
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION="${DURATION:-62}"
PORT="${PORT:-7447}"
CONTROLLER="${CONTROLLER:-tmi}"
OUT="${OUT:-out/demo}"
TARGET="${CARGO_TARGET_DIR:-target}"

echo "building the stations (release)..."
cargo build --release --quiet -p master-station -p slave-station
mkdir -p "$OUT"

"$TARGET/release/slave-station" --listen "tcp/127.0.0.1:$PORT" --duration "$((DURATION + 2))" \
    --record "$OUT/slave.mcap" --summary "$OUT/slave.json" >"$OUT/slave.log" 2>&1 &
slave=$!
trap 'kill "$slave" 2>/dev/null || true' EXIT
sleep 0.5
if ! kill -0 "$slave" 2>/dev/null; then
    echo "the slave station did not start:" >&2
    cat "$OUT/slave.log" >&2
    exit 1
fi

echo "running the pair for $DURATION s (slave on tcp/127.0.0.1:$PORT)..."
"$TARGET/release/master-station" --connect "tcp/127.0.0.1:$PORT" --duration "$DURATION" \
    --controller "$CONTROLLER" \
    --record "$OUT/master.mcap" --summary "$OUT/master.json" | tee "$OUT/master.log"
master_rc=${PIPESTATUS[0]}
wait "$slave"
slave_rc=$?
trap - EXIT

echo
cat "$OUT/slave.log"
echo
echo "recordings: $OUT/master.mcap $OUT/slave.mcap (open them in Foxglove)"
echo "summaries:  $OUT/master.json $OUT/slave.json"
exit $(( master_rc != 0 || slave_rc != 0 ))
