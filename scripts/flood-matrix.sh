#!/usr/bin/env bash
# The hostile-traffic matrix of issue 10, outside CI: the two flood tests (secure profile with
# access control, plain profile without) at three flood rates, interleaved, N rounds, each
# test run beside the host's own bare 1 kHz loop (`noisy-host run --profile quiet`).
#
#   cargo build --workspace --release && cargo test --release -p integration-tests --no-run
#   scripts/flood-matrix.sh --out /tmp/flood [--rounds 3] [--apart] [--fifo 80]
#   python3 scripts/flood-summary.py /tmp/flood     # the table of docs/bench/*-flood*.md
#
# --apart   the stations, the tests and the probe on CPU 0, the flooder on CPU 1 only: the
#           flooder's own CPU work off the stations' core, standing in for a flooder on
#           another machine (what lands on the stations is the traffic: receiving, decrypting,
#           the access-control verdict).
# --fifo P  both stations' control threads on SCHED_FIFO priority P (`[rt] fifo_priority`),
#           as a lab deployment runs them (needs root or RLIMIT_RTPRIO).
# --rates   the flood rates, puts/s, comma-separated (default 1,20000,0: 1 = the no-flood
#           baseline, 0 = as fast as the link takes them).
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=3 out="" apart=0 fifo="" rates="1,20000,0"
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --apart) apart=1; shift ;;
    --fifo) fifo="$2"; shift 2 ;;
    --rates) rates="$2"; shift 2 ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    *) echo "flood-matrix: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "$out" ] || { echo "flood-matrix: --out DIR is required" >&2; exit 2; }
probe=target/release/noisy-host
[ -x "$probe" ] || { echo "flood-matrix: build first: cargo build --workspace --release" >&2; exit 2; }
mkdir -p "$out"
records="$(cd "$out" && pwd)/records.jsonl"
: > "$records"
pin=()
if [ "$apart" = 1 ]; then
  command -v taskset >/dev/null || { echo "flood-matrix: --apart needs taskset" >&2; exit 2; }
  pin=(taskset -c 0)
  export TELEOP_FLOOD_CPUS=1
fi
[ -z "$fifo" ] || export TELEOP_FLOOD_RT_FIFO="$fifo"
export TELEOP_FLOOD_RECORD="$records"
cat > "$out/setup.json" <<JSON
{"commit": "$(git rev-parse --short HEAD)", "rounds": $rounds, "rates": "$rates",
 "apart": $apart, "fifo": "${fifo}", "started": "$(date -u +%FT%TZ)",
 "load_before": "$(cut -d' ' -f1-3 /proc/loadavg)", "cpus": $(nproc)}
JSON
IFS=, read -r -a rate_list <<< "$rates"
for round in $(seq 1 "$rounds"); do
  for rate in "${rate_list[@]}"; do
    for t in "secure a_flood_from_an_authenticated_rogue_peer_is_not_delivered" \
             "sessions a_flood_on_the_plain_profile_is_rejected_and_never_followed"; do
      set -- $t
      tag="r${round}-${1}-${rate}"
      echo "flood-matrix: round $round/$rounds, $1, rate $rate ($(date -u +%T))" >&2
      TELEOP_FLOOD_RATE="$rate" TELEOP_FLOOD_TAG="$tag" "${pin[@]}" "$probe" run --profile quiet \
        --report "$out/probe-$tag.json" -- \
        cargo test -q --release -p integration-tests --test "$1" -- "$2" --exact --nocapture \
        > "$out/$tag.log" 2>&1 || echo "flood-matrix: $tag FAILED (see $out/$tag.log)" >&2
    done
  done
done
echo "flood-matrix: $(wc -l < "$records") record(s) in $records" >&2
