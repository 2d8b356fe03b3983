#!/usr/bin/env bash
# Dropout lab without Docker: the slave and the master in two network namespaces joined by a
# veth pair (10.200.0.1/30 slave, 10.200.0.2/30 master; the addresses exist only inside the
# namespaces, nothing is routed off this machine). Once the pair is ENABLED the link is cut
# (`ip link set ... down`, on the master's end by default) for CUT_MS and restored; the slave summary must
# show: ENABLED -> HOLD (link_stale) within the watchdog budget, then HOLD -> ALIGNING
# (link_restored) -> ENABLED (aligned), with no jump at the resume.
#
#   sudo docker/netns-pair.sh                  # root needed (ip netns)
#   SKIP_CARGO=1 CUT_MS=200 CUT_AT_S=15 SLAVE_DURATION=30 docker/netns-pair.sh
#   DETECT_MAX_MS=20  JUMP_MAX_M=0.001         # thresholds (defaults shown)
#   TRANSPORT=udp                              # zenoh over UDP instead of TCP
#   CUT_SIDE=slave                             # set the slave's veth end down instead
#   MAX_HOLD_MS=1000                           # also fail if the HOLD lasts longer than this
#   RELAY=1 RELAY_ARGS="--delay-ms 20 --loss 0.01"   # through teleop-relay in a third namespace
#
# This kernel is built without sch_netem (`tc qdisc ... netem delay` fails with "Specified
# qdisc kind is unknown"), so delay, jitter and loss come from teleop-relay: with RELAY=1 the
# relay runs in its own namespace between two veth pairs (slave 10.200.0.1 <-> 10.200.0.2
# relay 10.200.0.5 <-> 10.200.0.6 master), listens on 10.200.0.5:7448 and forwards to the
# slave; the master dials the relay, so every byte crosses two real interfaces and the relay,
# with RELAY_ARGS (default `--delay-ms 10`) as its impairment. The cut is still `ip link set
# down` of a veth end (the master's: between master and relay; the slave's: between relay and
# slave), and the relay's summary (relay.json) is checked for the delay it applied.
# Outputs: docker/netns-out/{slave,master}.{json,mcap,log}.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
bin="${STATION_BIN_DIR:-${CARGO_TARGET_DIR:-$root/target}/release}"
out="${OUT_DIR:-$here/netns-out}"
slave_duration="${SLAVE_DURATION:-30}"
master_duration="${MASTER_DURATION:-$((slave_duration - 2))}"
cut_at="${CUT_AT_S:-15}"          # seconds after the slave starts (ALIGNING takes ~9.5 s)
cut_ms="${CUT_MS:-200}"
transport="${TRANSPORT:-tcp}"     # tcp or udp (zenoh unicast UDP link)
cut_side="${CUT_SIDE:-master}"    # whose veth end is set down: master or slave
max_hold_ms="${MAX_HOLD_MS:-}"    # optional bound on the HOLD the cut causes (report only if unset)
detect_max_ms="${DETECT_MAX_MS:-20}"   # the slave's watchdog_budget_ms (the budget in force
                                       # when the slave found the host too noisy: its link rule)
jump_max_m="${JUMP_MAX_M:-0.001}"
relay="${RELAY:-}"
relay_args="${RELAY_ARGS:---delay-ms 10}"

[[ $(id -u) == 0 ]] || { echo "netns-pair.sh: must run as root (ip netns)" >&2; exit 2; }

id="$$"
ns_s="teleop-slave-$id"
ns_m="teleop-master-$id"
ns_r="teleop-relay-$id"
if_s="vs$id"; if_m="vm$id"          # <= 15 characters
if_rs="vrs$id"; if_rm="vrm$id"      # the relay's two ends
addr_s=10.200.0.1; addr_m=10.200.0.2
addr_rs=10.200.0.2; addr_rm=10.200.0.5; addr_mr=10.200.0.6
pids=()

cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
    ip netns del "$ns_s" 2>/dev/null || true   # deleting a namespace deletes its veth end
    ip netns del "$ns_m" 2>/dev/null || true
    ip netns del "$ns_r" 2>/dev/null || true
}
trap cleanup EXIT INT TERM

if [[ -z "${SKIP_CARGO:-}" ]]; then
    (cd "$root" && cargo build --release -p master-station -p slave-station -p teleop-relay)
fi
for b in slave-station master-station ${relay:+teleop-relay}; do
    [[ -x "$bin/$b" ]] || { echo "netns-pair.sh: $bin/$b missing" >&2; exit 2; }
done

ip netns add "$ns_s"
ip netns add "$ns_m"
if [[ -z "$relay" ]]; then
    ip link add "$if_s" netns "$ns_s" type veth peer name "$if_m" netns "$ns_m"
    ip -n "$ns_s" addr add "$addr_s/30" dev "$if_s"
    ip -n "$ns_m" addr add "$addr_m/30" dev "$if_m"
    dial="$transport/$addr_s:7447"
    topology="$ns_s ($addr_s) <-veth-> $ns_m ($addr_m)"
else
    ip netns add "$ns_r"
    ip link add "$if_s" netns "$ns_s" type veth peer name "$if_rs" netns "$ns_r"
    ip link add "$if_rm" netns "$ns_r" type veth peer name "$if_m" netns "$ns_m"
    ip -n "$ns_s" addr add "$addr_s/30" dev "$if_s"
    ip -n "$ns_r" addr add "$addr_rs/30" dev "$if_rs"
    ip -n "$ns_r" addr add "$addr_rm/30" dev "$if_rm"
    ip -n "$ns_m" addr add "$addr_mr/30" dev "$if_m"
    ip -n "$ns_r" link set lo up
    ip -n "$ns_r" link set "$if_rs" up
    ip -n "$ns_r" link set "$if_rm" up
    dial="$transport/$addr_rm:7448"
    topology="$ns_s ($addr_s) <-veth-> $ns_r ($addr_rs | $addr_rm, teleop-relay $relay_args) <-veth-> $ns_m ($addr_mr)"
fi
for ns in "$ns_s" "$ns_m"; do ip -n "$ns" link set lo up; done
ip -n "$ns_s" link set "$if_s" up
ip -n "$ns_m" link set "$if_m" up

mkdir -p "$out"
rm -f "$out"/{slave,master,relay}.{json,mcap,log}
echo "== netns-pair: $topology; slave ${slave_duration} s," \
     "master ${master_duration} s, $transport, cut ${cut_ms} ms at t=${cut_at} s"

ip netns exec "$ns_s" "$bin/slave-station" --listen "$transport/$addr_s:7447" \
    --duration "$slave_duration" --summary "$out/slave.json" --record "$out/slave.mcap" \
    >"$out/slave.log" 2>&1 &
pids+=($!); slave_pid=$!
t0=$(date +%s.%N)
if [[ -n "$relay" ]]; then
    # shellcheck disable=SC2086 # RELAY_ARGS is a list of flags
    ip netns exec "$ns_r" "$bin/teleop-relay" --listen "$transport/$addr_rm:7448" \
        --forward "$transport/$addr_s:7447" $relay_args \
        --duration "$((slave_duration + 2))" --summary "$out/relay.json" \
        >"$out/relay.log" 2>&1 &
    pids+=($!); relay_pid=$!
fi
sleep 0.3
ip netns exec "$ns_m" "$bin/master-station" --connect "$dial" \
    --duration "$master_duration" --summary "$out/master.json" --record "$out/master.mcap" \
    >"$out/master.log" 2>&1 &
pids+=($!); master_pid=$!

# Sleep until the cut (relative to the slave's start), cut, restore.
now=$(date +%s.%N)
sleep "$(echo "$t0 + $cut_at - $now" | bc -l | sed 's/^\./0./;s/^-.*/0/')"
case "$cut_side" in
    master) cut_ns="$ns_m"; cut_if="$if_m" ;;
    slave) cut_ns="$ns_s"; cut_if="$if_s" ;;
    *) echo "netns-pair.sh: CUT_SIDE must be master or slave" >&2; exit 2 ;;
esac
t_down=$(date +%s.%N)
ip -n "$cut_ns" link set "$cut_if" down
sleep "$(echo "$cut_ms / 1000" | bc -l | sed 's/^\./0./')"
ip -n "$cut_ns" link set "$cut_if" up
t_up=$(date +%s.%N)
cut_start_s=$(echo "$t_down - $t0" | bc -l)
cut_len_ms=$(echo "($t_up - $t_down) * 1000" | bc -l)
printf '== %s end down at t=%.3f s (slave clock origin, +-~5 ms), restored after %.1f ms\n' \
    "$cut_side" "$cut_start_s" "$cut_len_ms"

slave_rc=0; master_rc=0
wait "$master_pid" || master_rc=$?
wait "$slave_pid" || slave_rc=$?
if [[ -n "$relay" ]]; then wait "$relay_pid" || { echo "FAIL: the relay exited non-zero"; slave_rc=1; }; fi
pids=()
echo "== exit codes: slave $slave_rc, master $master_rc"
echo "== slave output"; cat "$out/slave.log"
echo "== master output"; cat "$out/master.log"

fail=0
[[ $slave_rc == 0 && $master_rc == 0 ]] || { echo "FAIL: a station exited non-zero"; fail=1; }
for s in slave master; do
    [[ -s "$out/$s.json" ]] || { echo "FAIL: no $s summary"; exit 1; }
done

# The checks, on the slave's transitions around the cut.
verdict="$(jq -r --argjson c "$cut_start_s" --argjson mh "${max_hold_ms:-null}" --argjson d "$detect_max_ms" --argjson j "$jump_max_m" '
  .state_transitions as $t
  | ([$t[] | select(.from == "enabled" and .to == "hold" and .reason == "link_stale"
                    and .t_s >= $c - 0.1 and .t_s <= $c + 1.0)] | first) as $h
  | if $h == null then "FAIL: no enabled -> hold (link_stale) near the cut at t=\($c)" else
      ([$t[] | select(.t_s > $h.t_s)]) as $after
      | ($after[0] // {}) as $a1 | ($after[1] // {}) as $a2
      | [ "hold entered at t=\($h.t_s) s (cut at \($c | . * 1000 | round / 1000) s)",
          "hold lasted \((($a1.t_s // 0) - $h.t_s) * 1000 | round) ms, then \($a1.from // "?") -> \($a1.to // "?") (\($a1.reason // "?")) at \($a1.t_s // "?"), \($a2.from // "?") -> \($a2.to // "?") (\($a2.reason // "?")) at \($a2.t_s // "?")",
          "hold.detect_ms_max \(.hold.detect_ms_max) (<= \($d), or within the budget in force on a host the slave found too noisy), detect_over_budget_ms_max \(.hold.detect_over_budget_ms_max), budget in force up to \(.link_rule.budget_ms_max_used) ms (host too noisy: \(.link_rule.too_noisy)), drift_m_max \(.hold.drift_m_max), resume_jump_m_max \(.hold.resume_jump_m_max) (<= \($j))",
          (if .hold.detect_ms_max <= $d
              or (.link_rule.too_noisy and (.hold.detect_over_budget_ms_max // 1e9) <= 2)
           then empty else "FAIL: HOLD detected after \(.hold.detect_ms_max) ms > \($d) ms" end),
          (if $a1.to == "aligning" and $a1.reason == "link_restored" then empty
           else "FAIL: HOLD did not end in ALIGNING (link_restored)" end),
          (if $a2.to == "enabled" and $a2.reason == "aligned" then empty
           else "FAIL: ALIGNING did not end in ENABLED (aligned)" end),
          (if $mh == null or ((($a1.t_s // 1e9) - $h.t_s) * 1000) <= $mh then empty
           else "FAIL: HOLD lasted longer than \($mh) ms" end),
          (if .hold.resume_jump_m_max <= $j then empty
           else "FAIL: resume jump \(.hold.resume_jump_m_max) m > \($j) m" end)
        ] | join("\n")
    end' "$out/slave.json")"
echo "== checks"
echo "$verdict"
grep -q '^FAIL' <<<"$verdict" && fail=1

# The summary has only the max detection time over all HOLD entries. For each HOLD, show how
# late the slave's own control loop was in the 100 ms before it (from /slave/internal in the
# MCAP recording, JSON in uncompressed chunks): a HOLD detected late because the slave process
# itself was stalled is told apart from one the cut caused.
echo "== slave loop lateness before each HOLD (from slave.mcap)"
python3 - "$out/slave.mcap" "$out/slave.json" <<'PY' || echo "(recording not readable this way)"
import json, re, sys
raw = open(sys.argv[1], "rb").read()
summary = json.load(open(sys.argv[2]))
ticks = []
for m in re.finditer(rb'\{[^{}]*"lateness_us"[^{}]*\}', raw):
    try:
        o = json.loads(m.group(0))
        ticks.append((float(o["t_s"]), float(o["lateness_us"])))
    except (ValueError, KeyError):
        pass
if not ticks:
    raise SystemExit(1)
for t in summary["state_transitions"]:
    if t["to"] != "hold":
        continue
    w = [l for (ts, l) in ticks if t["t_s"] - 0.1 <= ts <= t["t_s"]]
    print(f'  hold at t={t["t_s"]:.3f} s ({t["from"]}, {t["reason"]}): '
          f'max loop lateness {max(w, default=0) / 1000:.1f} ms over {len(w)} ticks')
PY

echo "== slave.json digest"
jq -c '{tracking_error_m, hold, setpoint_age_us: .link.latency_us, seq_gaps: .link.seq_gaps,
        transitions: [.state_transitions[] | "\(.t_s)s \(.from)->\(.to) (\(.reason))"]}' \
    "$out/slave.json"
if [[ -n "$relay" ]]; then
    echo "== relay.json digest"
    jq -c '.directions | {up, down} | map_values({chunks_in, chunks_out, lost_random,
            stalled_by_loss, delay_ms: (.delay_ms | {p50, p99, max})})' "$out/relay.json"
    # shellcheck source=checks-lib.sh
    source "$here/checks-lib.sh"
    relay_checks "$out/relay.json" "$out/master.json" \
        "$(jq -r '.in_force_at_end[0].delay_ms // 0' "$out/relay.json")"
fi
echo "== master.json digest"
jq -c '{round_trip_us: .link.latency_us, seq_gaps: .link.seq_gaps, slave_liveliness_lost,
        transitions: [.state_transitions[] | "\(.t_s)s \(.from)->\(.to) (\(.reason))"]}' \
    "$out/master.json"

if [[ $fail == 0 ]]; then echo "== netns-pair: PASS"; else echo "== netns-pair: FAIL"; fi
exit $fail
