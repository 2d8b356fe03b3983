#!/usr/bin/env bash
# Where the secure profile's link cost goes (issue 10): the bare zenoh ping-pong of
# `teleop-bench ping`/`pong` (1 kHz, the rig's setpoint and slave-state keys), interleaved
# variants, N rounds, outside CI. Every variant in every round, so the host's drift over the
# run lands on all of them alike.
#
#   cargo build --workspace --release
#   scripts/link-cost.sh --out /tmp/link-cost [--rounds 3] [--duration 8] [--tls-bench BIN]
#   python3 scripts/link-cost-summary.py /tmp/link-cost
#
# Variants:
#   tcp          plain TCP peer to peer (the plain profile's link)
#   quic         the shipped secure profile: QUIC, mutual TLS 1.3, access control (teleop-certs)
#   quic-noacl   the same with access control off on both ends (what the ACL costs)
#   quic-1rt     quic with every zenoh runtime handed over to one worker thread (ZENOH_RUNTIME):
#                what zenoh's thread hand-offs cost
#   tcp-1rt      tcp with the same single runtime
#   tls          TLS over TCP with the same certificates and rules (zenoh's `tls/` link; unsound
#                in zenoh 1.10.2, eclipse-zenoh/zenoh#2557): only with --tls-bench BIN, a
#                teleop-bench built with `--features zenoh/transport_tls`, which the workspace
#                does not enable
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=3 duration=8 out="" tls_bench=""
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --tls-bench) tls_bench="$2"; shift 2 ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "link-cost: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "$out" ] || { echo "link-cost: --out DIR is required" >&2; exit 2; }
bench=target/release/teleop-bench
certs=target/release/teleop-certs
for b in "$bench" "$certs"; do
  [ -x "$b" ] || { echo "link-cost: build first: cargo build --workspace --release" >&2; exit 2; }
done
mkdir -p "$out"
out="$(cd "$out" && pwd)"
rig=lc$$
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
one_rt='(app:(worker_threads:1),acc:(handover:app),tx:(handover:app),rx:(handover:app),net:(handover:app))'
variants="tcp quic quic-noacl quic-1rt tcp-1rt"
[ -z "$tls_bench" ] || variants="$variants tls"
cat > "$out/setup.json" <<JSON
{"commit": "$(git rev-parse --short HEAD)", "rounds": $rounds, "duration_s": $duration,
 "variants": "$variants", "started": "$(date -u +%FT%TZ)",
 "load_before": "$(cut -d' ' -f1-3 /proc/loadavg)", "cpus": $(nproc)}
JSON
for round in $(seq 1 "$rounds"); do
  for v in $variants; do
    tag="r$round-$v"
    echo "link-cost: round $round/$rounds, $v ($(date -u +%T))" >&2
    b="$bench" env_rt=() pong_net=() ping_net=() key=() extra=() pong_extra=()
    p=$(port)
    case "$v" in
      tcp*)
        pong_net=(--listen "tcp/127.0.0.1:$p")
        ping_net=(--connect "tcp/127.0.0.1:$p")
        key=(--key "bench/$tag") ;;
      quic*|tls)
        dir="$out/certs-$tag"
        "$certs" init --rig "$rig" --out "$dir" --force \
          --slave-endpoint "quic/127.0.0.1:$p" --master-endpoint "quic/127.0.0.1:$(port)" \
          --roles master,slave >/dev/null
        pong_net=(--config "$dir/slave.json5")
        ping_net=(--config "$dir/master.json5")
        key=(--key "bench/$tag" --rig "$rig") ;;
    esac
    case "$v" in
      quic-noacl) extra=(--cfg "access_control/enabled:false") ;;
      *-1rt) env_rt=(ZENOH_RUNTIME="$one_rt") ;;
      tls)
        b="$tls_bench"
        extra=(--cfg 'transport/link/protocols:["tls"]'
               --cfg "connect/endpoints:[\"tls/127.0.0.1:$p\"]")
        pong_extra=(--cfg "listen/endpoints:[\"tls/127.0.0.1:$p\"]") ;;
    esac
    env "${env_rt[@]}" "$b" pong "${pong_net[@]}" "${key[@]}" --transport low-latency \
      "${extra[@]}" "${pong_extra[@]}" --duration $((duration + 20)) \
      --put-out "$out/pong-$tag.put.json" > "$out/pong-$tag.log" 2>&1 &
    pong=$!
    sleep 0.5
    env "${env_rt[@]}" "$b" ping "${ping_net[@]}" "${key[@]}" --transport low-latency \
      "${extra[@]}" --duration $((duration + 2)) --rate-hz 1000 \
      --out "$out/ping-$tag.csv" > "$out/ping-$tag.log" 2>&1 \
      || echo "link-cost: $tag ping FAILED (see $out/ping-$tag.log)" >&2
    # Resident memory of pong at its peak, then stop it.
    grep VmHWM "/proc/$pong/status" 2>/dev/null | awk '{print $2}' > "$out/pong-$tag.hwm_kb" || true
    # Its CPU time (user + system), s, from /proc (fields 14 and 15, in clock ticks).
    awk -v hz="$(getconf CLK_TCK)" '{print ($14 + $15) / hz}' "/proc/$pong/stat" \
      > "$out/pong-$tag.cpu_s" 2>/dev/null || true
    kill -TERM "$pong" 2>/dev/null || true
    wait "$pong" 2>/dev/null || true
  done
done
echo "link-cost: done, $(ls "$out"/ping-*.csv 2>/dev/null | wc -l) ping file(s) in $out" >&2
