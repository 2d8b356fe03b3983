#!/usr/bin/env bash
# Build the images, run the simulated pair on two private compose networks joined only
# through teleop-relay (compose.relay.yml) for ~30 s, print the summaries, check them, and
# clean up (compose down).
#
#   docker/run-relay-pair.sh                          # wifi preset, no cut
#   SKIP_BUILD=1 RELAY_PRESET=cellular LINK_RTT_MS=200 docker/run-relay-pair.sh
#   RELAY_CUT_AT_S=12 RELAY_CUT_FOR_S=2 docker/run-relay-pair.sh   # a 2 s partition at 12 s
#
# Exit status 0 (PASS) when: every service exited 0; the slave reached ENABLED; the relay
# forwarded both ways with the preset's delay (its own p50 at least the preset's fixed delay)
# and the master's round trip p50 is at least twice that delay (the link really is the
# relay's); the slave HOLDs at most MAX_HOLDS_PER_MIN (2) times a started minute outside the
# cut; with a cut, the slave entered HOLD during it, at least one of its HOLDs named a
# link fault, and it was ENABLED again afterwards. 1 otherwise. Outputs stay in docker/out/.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export SLAVE_DURATION="${SLAVE_DURATION:-30}"
export MASTER_DURATION="${MASTER_DURATION:-$((SLAVE_DURATION - 2))}"
export RELAY_DURATION="${RELAY_DURATION:-$((SLAVE_DURATION + 2))}"
export RELAY_PRESET="${RELAY_PRESET:-wifi}"
export RELAY_CUT_AT_S="${RELAY_CUT_AT_S:-3600}"
export RELAY_CUT_FOR_S="${RELAY_CUT_FOR_S:-1}"
project="${COMPOSE_PROJECT:-manip-teleop-relay-pair}"
# shellcheck source=checks-lib.sh
source "$here/checks-lib.sh"
delay_ms="$(preset_delay_ms "$RELAY_PRESET")"

# shellcheck source=compose-lib.sh
source "$here/compose-lib.sh"
compose_setup run-relay-pair.sh "$project" "$here/compose.relay.yml"

mkdir -p "$here/out"
rm -f "$here/out"/{slave,master}.{json,mcap} "$here/out/relay.json"
cleanup

cut="none"
if awk -v a="$RELAY_CUT_AT_S" -v d="$MASTER_DURATION" 'BEGIN { exit !(a < d) }'; then
    cut="${RELAY_CUT_FOR_S} s at ${RELAY_CUT_AT_S} s"
fi
echo "== run-relay-pair: preset $RELAY_PRESET (delay $delay_ms ms each way), cut $cut;" \
    "slave ${SLAVE_DURATION} s, master ${MASTER_DURATION} s (${compose[*]})"
dc up -d
ids=()
for s in slave relay master; do ids+=("$(dc ps -q "$s")"); done
codes="$(timeout $((RELAY_DURATION + 60)) docker wait "${ids[@]}" || echo "timeout")"
dc logs --no-color > "$here/out/compose-relay.log" 2>&1 || true
read -r slave_rc relay_rc master_rc <<<"$(echo $codes)" || true
echo "== exit codes: slave ${slave_rc:-?}, relay ${relay_rc:-?}, master ${master_rc:-?}"
echo "== output (docker/out/compose-relay.log)"
cat "$here/out/compose-relay.log"

fail=0
for s in slave master relay; do
    [[ -s "$here/out/$s.json" ]] || { echo "FAIL: no $s summary"; fail=1; }
done
[[ "${slave_rc:-1}" == 0 ]] || { echo "FAIL: slave exit status ${slave_rc:-?}"; fail=1; }
[[ "${relay_rc:-1}" == 0 ]] || { echo "FAIL: relay exit status ${relay_rc:-?}"; fail=1; }
[[ "${master_rc:-1}" == 0 ]] || { echo "FAIL: master exit status ${master_rc:-?}"; fail=1; }
[[ $fail == 0 ]] || { echo "== run-relay-pair: FAIL"; exit 1; }

s="$here/out/slave.json" m="$here/out/master.json" r="$here/out/relay.json"
echo "== relay"
jq -c '.directions | map_values({chunks_in, chunks_out, lost_random, lost_burst,
        held_by_outage, delay_ms: (.delay_ms | {p50, p99, max})})' "$r"
echo "== slave transitions"
jq -r '.state_transitions[] | "  \(.t_s) s  \(.from) -> \(.to) (\(.reason))"' "$s"
echo "== master round trip (us) $(jq -c .link.latency_us "$m")"

if ! jq -e 'any(.state_transitions[]; .to == "enabled")' "$s" >/dev/null; then
    echo "FAIL: the slave never reached ENABLED"; fail=1
fi
relay_checks "$r" "$m" "$delay_ms"
# Following, not flapping: HOLDs outside the cut (and its second after) at most
# MAX_HOLDS_PER_MIN (default 2) per started minute of the master's run.
max_holds_per_min="${MAX_HOLDS_PER_MIN:-2}"
cut_from="${RELAY_CUT_AT_S}"
cut_to="$(awk -v a="$RELAY_CUT_AT_S" -v f="$RELAY_CUT_FOR_S" 'BEGIN { print a + f + 1 }')"
holds="$(jq --argjson d "$MASTER_DURATION" --argjson a "$cut_from" --argjson b "$cut_to" '
    [.state_transitions[] | select(.to == "hold" and .t_s < $d and (.t_s < $a - 1 or .t_s > $b))]
    | length' "$s")"
allowed="$(awk -v d="$MASTER_DURATION" -v m="$max_holds_per_min" \
    'BEGIN { a = m * d / 60; printf "%d", (a == int(a)) ? a : int(a) + 1 }')"
echo "== slave HOLDs outside the cut: $holds (allowed $allowed)"
[[ $holds -le $allowed ]] || { echo "FAIL: the slave HOLDs $holds times outside the cut"; fail=1; }
if [[ "$cut" != none ]]; then
    # The cut's HOLD: a HOLD entered during the cut (at most 1 s after it began: the slave's
    # budget is at most 100 ms, the clocks of the relay and the slave start about together),
    # and ENABLED again after it.
    end="$(awk -v a="$RELAY_CUT_AT_S" -v f="$RELAY_CUT_FOR_S" 'BEGIN { print a + f }')"
    if ! jq -e --argjson a "$RELAY_CUT_AT_S" --argjson e "$end" '
            any(.state_transitions[]; .to == "hold" and .t_s >= $a - 1 and .t_s <= $e + 1)' \
            "$s" >/dev/null; then
        echo "FAIL: no slave HOLD during the cut"; fail=1
    fi
    if ! jq -e --argjson e "$end" '
            any(.state_transitions[]; .to == "enabled" and .t_s > $e)' "$s" >/dev/null; then
        echo "FAIL: the slave was not ENABLED again after the cut"; fail=1
    fi
    if ! jq -e '.hold.entries_without_link_fault < .hold.entries' "$s" >/dev/null; then
        echo "FAIL: no HOLD of the slave named a link fault"; fail=1
    fi
fi

if [[ $fail == 0 ]]; then echo "== run-relay-pair: PASS"; else echo "== run-relay-pair: FAIL"; fi
exit $fail
