#!/usr/bin/env bash
# The relayed compose pair (compose.relay.yml) through a sequence of faults, each checked from
# the summaries: the CI's containerised scenario (about a minute).
#
#   docker/run-fault-pair.sh                    # build the images, run, check; exit 0 = PASS
#   SKIP_BUILD=1 RELAY_PRESET=cellular LINK_RTT_MS=200 docker/run-fault-pair.sh
#
# The timeline, in seconds after `up` (the variables move it):
#   KILL_AT (14)      docker kill the slave (SIGKILL), docker start it again RESTART_AFTER (1) s later
#                     (the new slave starts at its start pose: ~10 s of ALIGNING follow)
#   CUT_AT (34)       the relay partitions both directions for CUT_FOR (2) s (scheduled in the relay)
#   PAUSE_AT (44)     docker pause the master (its cgroup frozen), unpause PAUSE_FOR (2) s later
# the link impaired all along by RELAY_PRESET (campus: 5 ms each way, normal jitter 1 ms, 1 %
# loss). The master runs MASTER_DURATION (54) s, each life of the slave SLAVE_DURATION (42) s
# (the second life outlives the master), the relay RELAY_DURATION (60) s.
#
# Checks (PASS when all hold; margins for a loaded host: MARGIN_S, 1 s):
# - every service exited 0 (the slave's second life); the relay forwarded both ways with at
#   least the preset's delay and the master's round trip p50 is at least twice it;
# - slave killed: the master entered HOLD or FAULT within MARGIN_S of the kill, left HOLD
#   (link_restored) within REARM_BUDGET_S (6: the new slave's start-up and zenoh's reconnect
#   through the relay) of the restart and was ENABLED again within RESTART_BUDGET_S (20: the
#   new slave's ALIGNING from its start pose, ~10 s, included);
# - cut: the slave (second life) entered HOLD within MARGIN_S of the cut's start, left HOLD
#   (hold -> aligning, link_restored) within MARGIN_S of the heal and was ENABLED after it;
# - pause: the same for the master's pause, from the slave's side;
# - no jump: the slave's largest step on leaving HOLD and its drift in HOLD at most 1 mm;
# - following, not flapping: the slave HOLDs at most MAX_HOLDS_PER_MIN (2) times a started
#   minute outside the faults' windows (their start - 1 s to their end + 2 s).
# A fault's times are taken when its docker command has returned, so the stations may see it
# end a little earlier: the checks after an end allow 0.2 s before it.
# Times are put on one clock with each container's start (docker inspect .State.StartedAt):
# the stations' and the relay's t = 0 is their process start.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
KILL_AT="${KILL_AT:-14}" RESTART_AFTER="${RESTART_AFTER:-1}"
CUT_AT="${CUT_AT:-34}" CUT_FOR="${CUT_FOR:-2}"
PAUSE_AT="${PAUSE_AT:-44}" PAUSE_FOR="${PAUSE_FOR:-2}"
MARGIN_S="${MARGIN_S:-1}" REARM_BUDGET_S="${REARM_BUDGET_S:-6}"
RESTART_BUDGET_S="${RESTART_BUDGET_S:-20}"
export MASTER_DURATION="${MASTER_DURATION:-54}"
export SLAVE_DURATION="${SLAVE_DURATION:-42}"
export RELAY_DURATION="${RELAY_DURATION:-60}"
export RELAY_PRESET="${RELAY_PRESET:-campus}"
export RELAY_CUT_AT_S="$CUT_AT" RELAY_CUT_FOR_S="$CUT_FOR" RELAY_CUT_KIND=partition
project="${COMPOSE_PROJECT:-manip-teleop-fault-pair}"
# shellcheck source=checks-lib.sh
source "$here/checks-lib.sh"
delay_ms="$(preset_delay_ms "$RELAY_PRESET")"

# shellcheck source=compose-lib.sh
source "$here/compose-lib.sh"
compose_setup run-fault-pair.sh "$project" "$here/compose.relay.yml"

out="$here/out"
mkdir -p "$out"
rm -f "$out"/{slave,master}.{json,mcap} "$out/relay.json"
cleanup

now() { date +%s.%N; }
# started ID: the container's (last) start, seconds since the epoch.
started() { date -d "$(docker inspect -f '{{.State.StartedAt}}' "$1")" +%s.%N; }
# at T: sleeps until T seconds after the start of the run.
at() { local w; w="$(awk -v t0="$t0" -v t="$1" -v n="$(now)" 'BEGIN { d = t0 + t - n; print (d > 0) ? d : 0 }')"; sleep "$w"; }

echo "== run-fault-pair: preset $RELAY_PRESET (delay $delay_ms ms each way); slave killed at" \
    "${KILL_AT} s (back ${RESTART_AFTER} s later), cut ${CUT_FOR} s at ${CUT_AT} s, master" \
    "paused ${PAUSE_FOR} s at ${PAUSE_AT} s (${compose[*]})"
t0="$(now)"
dc up -d
slave="$(dc ps -q slave)" relay="$(dc ps -q relay)" master="$(dc ps -q master)"
relay_t0="$(started "$relay")" master_t0="$(started "$master")"

at "$KILL_AT"; t_kill="$(now)"; docker kill "$slave" >/dev/null
at "$(awk -v a="$KILL_AT" -v b="$RESTART_AFTER" 'BEGIN { print a + b }')"
docker start "$slave" >/dev/null; slave_t0="$(started "$slave")"
at "$PAUSE_AT"; t_pause="$(now)"; docker pause "$master" >/dev/null
at "$(awk -v a="$PAUSE_AT" -v b="$PAUSE_FOR" 'BEGIN { print a + b }')"
docker unpause "$master" >/dev/null; t_unpause="$(now)"

codes="$(timeout $((RELAY_DURATION + 60)) docker wait "$slave" "$relay" "$master" || echo timeout)"
dc logs --no-color > "$out/compose-fault.log" 2>&1 || true
read -r slave_rc relay_rc master_rc <<<"$(echo $codes)" || true
echo "== exit codes: slave ${slave_rc:-?}, relay ${relay_rc:-?}, master ${master_rc:-?}" \
    "(output in docker/out/compose-fault.log)"

fail=0
for s in slave master relay; do
    [[ -s "$out/$s.json" ]] || { echo "FAIL: no $s summary"; fail=1; }
done
[[ "${slave_rc:-1}" == 0 ]] || { echo "FAIL: slave exit status ${slave_rc:-?}"; fail=1; }
[[ "${relay_rc:-1}" == 0 ]] || { echo "FAIL: relay exit status ${relay_rc:-?}"; fail=1; }
[[ "${master_rc:-1}" == 0 ]] || { echo "FAIL: master exit status ${master_rc:-?}"; fail=1; }
[[ $fail == 0 ]] || { tail -50 "$out/compose-fault.log"; echo "== run-fault-pair: FAIL"; exit 1; }

s="$out/slave.json" m="$out/master.json" r="$out/relay.json"
# Each fault on the clock of the station that must see it (s after that process started).
rel() { awk -v t="$1" -v z="$2" 'BEGIN { printf "%.3f", t - z }'; }
cut_wall="$(jq -r '[.events[] | select(.what | startswith("cut"))][0].t_s // empty' "$r")"
heal_wall="$(jq -r '[.events[] | select(.what | startswith("heal"))][0].t_s // empty' "$r")"
if [[ -z "$cut_wall" || -z "$heal_wall" ]]; then
    echo "FAIL: the relay's summary has no cut and heal events"; exit 1
fi
cut_s="$(rel "$(awk -v a="$relay_t0" -v b="$cut_wall" 'BEGIN { printf "%.6f", a + b }')" "$slave_t0")"
heal_s="$(rel "$(awk -v a="$relay_t0" -v b="$heal_wall" 'BEGIN { printf "%.6f", a + b }')" "$slave_t0")"
pause_s="$(rel "$t_pause" "$slave_t0")" unpause_s="$(rel "$t_unpause" "$slave_t0")"
kill_m="$(rel "$t_kill" "$master_t0")" restart_m="$(rel "$slave_t0" "$master_t0")"

echo "== relay"
jq -c '.directions | {up, down} | map_values({chunks_in, chunks_out, stalled_by_loss,
        held_by_outage, delay_ms: (.delay_ms | {p50, p99, max})})' "$r"
echo "== master transitions (kill at $kill_m s, restart at $restart_m s of the master's clock)"
jq -r '.state_transitions[] | "  \(.t_s) s  \(.from) -> \(.to) (\(.reason))"' "$m"
echo "== slave transitions, second life (cut $cut_s..$heal_s s, pause $pause_s..$unpause_s s)"
jq -r '.state_transitions[] | "  \(.t_s) s  \(.from) -> \(.to) (\(.reason))"' "$s"
echo "== master round trip (us) $(jq -c .link.latency_us "$m")"

relay_checks "$r" "$m" "$delay_ms"
check "slave killed: the master entered HOLD or FAULT within ${MARGIN_S} s" \
    'any(.state_transitions[]; (.to == "hold" or .to == "fault") and .t_s >= $a - 0.2 and .t_s <= $a + $g)' \
    "$m" --argjson a "$kill_m" --argjson g "$MARGIN_S"
check "slave restarted: the master left HOLD within ${REARM_BUDGET_S} s" \
    'any(.state_transitions[]; .from == "hold" and .reason == "link_restored" and .t_s > $r and .t_s <= $r + $b)' \
    "$m" --argjson r "$restart_m" --argjson b "$REARM_BUDGET_S"
check "slave restarted: the master ENABLED again within ${RESTART_BUDGET_S} s" \
    'any(.state_transitions[]; .to == "enabled" and .t_s > $r and .t_s <= $r + $b)' \
    "$m" --argjson r "$restart_m" --argjson b "$RESTART_BUDGET_S"
for fault in "cut:$cut_s:$heal_s" "master paused:$pause_s:$unpause_s"; do
    IFS=: read -r name from to <<<"$fault"
    check "$name: the slave entered HOLD within ${MARGIN_S} s" \
        'any(.state_transitions[]; .to == "hold" and .t_s >= $a - 0.2 and .t_s <= $a + $g)' \
        "$s" --argjson a "$from" --argjson g "$MARGIN_S"
    check "$name: the slave left HOLD within ${MARGIN_S} s of the link's return" \
        'any(.state_transitions[]; .from == "hold" and .reason == "link_restored" and .t_s >= $e - 0.2 and .t_s <= $e + $g)' \
        "$s" --argjson e "$to" --argjson g "$MARGIN_S"
    check "$name: the slave was ENABLED again" \
        'any(.state_transitions[]; .to == "enabled" and .t_s >= $e - 0.2)' "$s" --argjson e "$to"
done
check "no jump on leaving HOLD, no drift in HOLD (at most 1 mm)" \
    '.hold.resume_jump_m_max <= 0.001 and .hold.drift_m_max <= 0.001' "$s"
max_holds_per_min="${MAX_HOLDS_PER_MIN:-2}"
holds="$(jq --argjson c "$cut_s" --argjson h "$heal_s" --argjson p "$pause_s" \
    --argjson u "$unpause_s" --argjson d "$MASTER_DURATION" --argjson z "$restart_m" '
    [.state_transitions[] | select(.to == "hold" and .t_s < $d - $z)
     | select((.t_s < $c - 1 or .t_s > $h + 2) and (.t_s < $p - 1 or .t_s > $u + 2))]
    | length' "$s")"
allowed="$(awk -v d="$MASTER_DURATION" -v m="$max_holds_per_min" \
    'BEGIN { a = m * d / 60; printf "%d", (a == int(a)) ? a : int(a) + 1 }')"
if [[ $holds -le $allowed ]]; then
    echo "ok: the slave HOLDs $holds times outside the faults (allowed $allowed)"
else
    echo "FAIL: the slave HOLDs $holds times outside the faults (allowed $allowed)"; fail=1
fi

if [[ $fail == 0 ]]; then echo "== run-fault-pair: PASS"; else echo "== run-fault-pair: FAIL"; fi
exit $fail
