#!/usr/bin/env bash
# Build the station image, run the simulated master/slave pair on a private compose network
# for ~30 s, print both summaries, check them, and clean up (compose down).
#
#   docker/run-pair.sh                       # build + run 30 s
#   SKIP_BUILD=1 docker/run-pair.sh          # reuse manip-teleop/station:latest
#   SLAVE_DURATION=40 MASTER_DURATION=38 docker/run-pair.sh
#   SECURE=1 docker/run-pair.sh              # the secure variant (compose.secure.yml): mutual
#                                            # TLS over QUIC, access control (teleop-certs)
#   MAX_TRACKING_M=0.005                     # threshold on the slave's tracking_error_m.max
#   MAX_HOLDS_PER_MIN=1                      # HOLDs (no link fault injected) per started minute
#   target/release/noisy-host run --profile noisy -- docker/run-pair.sh   # on a noisy host
#
# Exit status: 0 if both stations exited 0, the slave reached ENABLED, its tracking error
# (max, while ENABLED) is <= MAX_TRACKING_M and the pair HOLDs at most MAX_HOLDS_PER_MIN
# times per started minute; 1 otherwise. Outputs stay in docker/out/.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export SLAVE_DURATION="${SLAVE_DURATION:-30}"
export MASTER_DURATION="${MASTER_DURATION:-$((SLAVE_DURATION - 2))}"
max_tracking="${MAX_TRACKING_M:-0.005}"
max_holds_per_min="${MAX_HOLDS_PER_MIN:-1}"
project="${COMPOSE_PROJECT:-manip-teleop-pair}"

# shellcheck source=compose-lib.sh
source "$here/compose-lib.sh"
compose_setup run-pair.sh "$project" "$here/compose.yml"

mkdir -p "$here/out"
rm -f "$here/out"/{slave,master}.{json,mcap}
cleanup

if [[ -n "${SECURE:-}" ]]; then
    # The secure variant: certificates and Zenoh configurations for rig `docker`, the slave
    # dialled as quic/slave:7447, named relative to the containers' `/` (mounted at /certs).
    certs="${CARGO_TARGET_DIR:-$here/../target}/release/teleop-certs"
    [[ -x "$certs" ]] || { echo "run-pair.sh: $certs missing (cargo build --release -p teleop-certs)" >&2; exit 2; }
    rm -rf "$here/out/certs"
    (cd "$here/out" && "$certs" init --rig docker --out certs --roles master,slave \
        --slave-endpoint quic/slave:7447 --slave-listen quic/0.0.0.0:7447 --paths relative) >/dev/null
    sed -i 's#"certs/#"/certs/#g' "$here"/out/certs/*.json5
    export COMPOSE_OVERRIDE="$here/compose.secure.yml"
    echo "== run-pair: secure variant (QUIC, mutual TLS 1.3, access control; docker/out/certs)"
fi

echo "== run-pair: slave ${SLAVE_DURATION} s, master ${MASTER_DURATION} s (${compose[*]})"
dc up -d
slave_id="$(dc ps -q slave)"
master_id="$(dc ps -q master)"
codes="$(timeout $((SLAVE_DURATION + 60)) docker wait "$slave_id" "$master_id" || echo "timeout")"
dc logs --no-color > "$here/out/compose.log" 2>&1 || true
read -r slave_rc master_rc <<<"$(echo $codes)" || true
echo "== exit codes: slave ${slave_rc:-?}, master ${master_rc:-?}"

echo "== station output (docker/out/compose.log)"
cat "$here/out/compose.log"

fail=0
for s in slave master; do
    [[ -s "$here/out/$s.json" ]] || { echo "FAIL: no $s summary"; fail=1; }
done
[[ "${slave_rc:-1}" == 0 ]] || { echo "FAIL: slave exit status ${slave_rc:-?}"; fail=1; }
[[ "${master_rc:-1}" == 0 ]] || { echo "FAIL: master exit status ${master_rc:-?}"; fail=1; }

if [[ -s "$here/out/slave.json" ]]; then
    echo "== slave.json digest"
    jq -c '{tracking_error_m, hold, link: {rx: .link.rx, seq_gaps: .link.seq_gaps,
            setpoint_age_us: .link.latency_us}, setpoint_tick_wait_us,
            loop: {overruns: .loop.overruns, lateness_us: .loop.lateness_us},
            transitions: [.state_transitions[] | "\(.t_s)s \(.from)->\(.to) (\(.reason))"]}' \
        "$here/out/slave.json"
    if ! jq -e 'any(.state_transitions[]; .to == "enabled")' "$here/out/slave.json" >/dev/null; then
        echo "FAIL: the slave never reached ENABLED"; fail=1
    fi
    if ! jq -e --argjson m "$max_tracking" \
            '.tracking_error_m.max != null and .tracking_error_m.max <= $m' \
            "$here/out/slave.json" >/dev/null; then
        echo "FAIL: slave tracking_error_m.max $(jq .tracking_error_m.max "$here/out/slave.json") > $max_tracking m"
        fail=1
    fi
fi
if [[ -s "$here/out/slave.json" && -s "$here/out/master.json" ]]; then
    # No link fault is injected: every HOLD during the run (the slave's before the master
    # stops, all of the master's) is the host's doing. At most MAX_HOLDS_PER_MIN per started
    # minute (the link rule forgives one outlier stall a minute, see docs/stations.md).
    holds="$(jq -s --argjson d "$MASTER_DURATION" '
        ([.[0].state_transitions[] | select(.to == "hold" and .t_s < $d)] | length)
        + ([.[1].state_transitions[] | select(.to == "hold")] | length)' \
        "$here/out/slave.json" "$here/out/master.json")"
    allowed="$(awk -v d="$MASTER_DURATION" -v m="$max_holds_per_min" \
        'BEGIN { a = m * d / 60; printf "%d", (a == int(a)) ? a : int(a) + 1 }')"
    echo "== HOLDs during the run, both stations: $holds (allowed $allowed); link rule:" \
        "$(jq -c '{slave: .link_rule | {budget_ms_max_used, too_noisy, own_stall_ms_max, peer_stall_ms_max, gaps_coasted}}' "$here/out/slave.json")" \
        "$(jq -c '{master: .link_rule | {budget_ms_max_used, too_noisy, own_stall_ms_max, peer_stall_ms_max, gaps_coasted}}' "$here/out/master.json")"
    [[ $holds -le $allowed ]] || { echo "FAIL: $holds HOLDs > $allowed"; fail=1; }
fi
if [[ -s "$here/out/master.json" ]]; then
    echo "== master.json digest"
    jq -c '{round_trip_us: .link.latency_us, rx: .link.rx, seq_gaps: .link.seq_gaps,
            slave_liveliness_lost, me_stale_ticks: .null_space.me_stale_ticks,
            loop: {overruns: .loop.overruns, lateness_us: .loop.lateness_us},
            transitions: [.state_transitions[] | "\(.t_s)s \(.from)->\(.to) (\(.reason))"]}' \
        "$here/out/master.json"
fi

if [[ $fail == 0 ]]; then echo "== run-pair: PASS"; else echo "== run-pair: FAIL"; fi
exit $fail
