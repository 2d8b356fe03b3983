#!/usr/bin/env bash
# The loopback pair on the W task for DURATION s under a noisy-host load profile, then the
# verdict of issue 7: at most MAX_HOLDS_PER_MIN HOLD entries per minute that no link fault
# caused (no link fault is injected, so every HOLD of either station during the run counts;
# the stations' own hold.entries_without_link_fault is printed beside). Prints the host's
# bare 1 kHz loop lateness measured during the run next to it.
#
#   scripts/soak.sh                                  # 300 s under --profile noisy
#   PROFILE=quiet DURATION=60 scripts/soak.sh        # the same on the unloaded host
#   PROFILE=hostile scripts/soak.sh                  # noisy + SIGSTOP stalls of the stations
#   SKIP_BUILD=1 BIN=/path/to/release scripts/soak.sh   # other binaries
#
# Needs jq for the verdict. Outputs (summaries, logs, load report) stay in $OUT.
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION="${DURATION:-300}"
PROFILE="${PROFILE:-noisy}"
PORT="${PORT:-7460}"
OUT="${OUT:-out/soak}"
MAX_HOLDS_PER_MIN="${MAX_HOLDS_PER_MIN:-1}"
TARGET="${CARGO_TARGET_DIR:-target}"
BIN="${BIN:-$TARGET/release}"

if [[ -z "${SKIP_BUILD:-}" ]]; then
    echo "building (release)..."
    cargo build --release --quiet --workspace --bins
fi
command -v jq >/dev/null || { echo "soak.sh: jq is needed for the verdict" >&2; exit 2; }
mkdir -p "$OUT"
rm -f "$OUT"/{slave,master}.{json,log} "$OUT/load.json"

echo "soak: the pair for $DURATION s under noisy-host --profile $PROFILE (port $PORT, outputs in $OUT)"
"$BIN/noisy-host" run --profile "$PROFILE" --report "$OUT/load.json" -- bash -c '
    set -u
    bin=$1 port=$2 duration=$3 out=$4
    "$bin/slave-station" --listen "tcp/127.0.0.1:$port" --duration "$((duration + 3))" \
        --summary "$out/slave.json" >"$out/slave.log" 2>&1 &
    slave=$!
    # The slave is ready when its port accepts connections.
    for _ in $(seq 100); do
        (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && break
        kill -0 "$slave" 2>/dev/null || { echo "the slave did not start:"; cat "$out/slave.log"; exit 1; }
        sleep 0.1
    done
    "$bin/master-station" --connect "tcp/127.0.0.1:$port" --duration "$duration" \
        --summary "$out/master.json" >"$out/master.log" 2>&1
    m=$?
    wait "$slave"
    s=$?
    exit $((m | s))
' soak "$BIN" "$PORT" "$DURATION" "$OUT"
echo

fail=0
for s in slave master; do
    [[ -s "$OUT/$s.json" ]] || { echo "FAIL: no $s summary"; fail=1; continue; }
    jq -r --arg s "$s" 'def r: (. // 0) * 10 | round / 10;
        "\($s): HOLD entries \(.hold.entries) (\(.hold.entries_without_link_fault) without a link fault), detect max \(.hold.detect_ms_max | r) ms; budget in force up to \(.link_rule.budget_ms_max_used | r) ms, too noisy for \(.link_rule.too_noisy_s | floor) s; longest stalls own \(.link_rule.own_stall_ms_max | r) ms, peer \(.link_rule.peer_stall_ms_max | r) ms, delivery \(.link_rule.delivery_excess_ms_max | r) ms; \(.link_rule.gaps_coasted) gaps coasted; loop overruns \(.loop.overruns), lateness p99 \(.loop.lateness_us.p99 | r) us max \(.loop.lateness_us.max | r) us"' "$OUT/$s.json"
    grep -E "WARN|ERROR" "$OUT/$s.log" | sed "s/^/  $s log: /" || true
done
if [[ -s "$OUT/load.json" ]]; then
    jq -r 'def r: (. // 0) * 10 | round / 10;
        "host bare 1 kHz loop during the run: lateness p50 \(.probe.p50_us | r) us, p99 \(.probe.p99_us | r) us, p99.9 \(.probe.p99_9_us | r) us, max \(.probe.max_us | r) us"' "$OUT/load.json" 2>/dev/null || true
fi
if [[ $fail == 0 ]]; then
    # No link fault is injected here, so every HOLD during the run is the host's doing: count
    # them all (not only the ones the stations could prove were host stalls), except the
    # slave's HOLD when the master exits at the end.
    holds=$(jq -s --argjson d "$DURATION" '
        ([.[0].state_transitions[] | select(.to == "hold" and .t_s < $d)] | length)
        + ([.[1].state_transitions[] | select(.to == "hold")] | length)' \
        "$OUT/slave.json" "$OUT/master.json")
    proven=$(jq -s '[.[].hold.entries_without_link_fault] | add' "$OUT/slave.json" "$OUT/master.json")
    allowed=$(awk -v d="$DURATION" -v m="$MAX_HOLDS_PER_MIN" \
        'BEGIN { a = m * d / 60; printf "%d", (a == int(a)) ? a : int(a) + 1 }')
    enabled=$(jq -e 'any(.state_transitions[]; .to == "enabled")' "$OUT/slave.json" >/dev/null && echo yes || echo no)
    echo "HOLDs during the run, both stations: $holds ($proven of them proven host stalls by the stations; allowed $allowed for $DURATION s); slave reached ENABLED: $enabled"
    [[ $holds -le $allowed && $enabled == yes ]] || fail=1
fi
if [[ $fail == 0 ]]; then echo "soak: PASS"; else echo "soak: FAIL"; fi
exit $fail
