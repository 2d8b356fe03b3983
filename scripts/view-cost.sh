#!/usr/bin/env bash
# What the live view costs the stations (issue 13: "adds nothing measurable to the stations'
# loop timing or round trip"): a pair on the W task for --duration s, without and with a
# `teleop-view` dialling both stations and one WebSocket client reading every frame,
# interleaved, N rounds, each beside the host's bare 1 kHz loop (`noisy-host run --profile
# quiet`). Outside CI.
#
#   cargo build --workspace --release
#   scripts/view-cost.sh --out /tmp/view-cost [--rounds 3] [--duration 20]
#   python3 scripts/view-cost-summary.py /tmp/view-cost
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=3 duration=20 out=""
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "view-cost: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "$out" ] || { echo "view-cost: --out DIR is required" >&2; exit 2; }
bin=target/release
for b in slave-station master-station teleop-view noisy-host; do
  [ -x "$bin/$b" ] || { echo "view-cost: build first: cargo build --workspace --release" >&2; exit 2; }
done
mkdir -p "$out"
out="$(cd "$out" && pwd)"
bin="$(cd "$bin" && pwd)"
cat > "$out/setup.json" <<JSON
{"commit": "$(git rev-parse --short HEAD)", "rounds": $rounds, "duration_s": $duration,
 "started": "$(date -u +%FT%TZ)", "load_before": "$(cut -d' ' -f1-3 /proc/loadavg)", "cpus": $(nproc)}
JSON
echo 'initial_ee_m = [0.415, 0.115]' > "$out/slave.toml"

# One round of one variant, run by noisy-host beside its bare loop.
cat > "$out/round.sh" <<'ROUND'
#!/usr/bin/env bash
set -euo pipefail
bin="$1" dir="$2" variant="$3" duration="$4"
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
p=$(port) q=$(port)
"$bin/slave-station" --listen "tcp/127.0.0.1:$p" --station-config "$dir/../slave.toml" \
  --duration $((duration + 4)) --summary "$dir/slave.json" > "$dir/slave.log" 2>&1 &
slave=$!
sleep 0.5
"$bin/master-station" --connect "tcp/127.0.0.1:$p" --listen "tcp/127.0.0.1:$q" \
  --duration "$duration" --summary "$dir/master.json" > "$dir/master.log" 2>&1 &
master=$!
if [ "$variant" = view ]; then
  "$bin/teleop-view" --connect "tcp/127.0.0.1:$p" --connect "tcp/127.0.0.1:$q" \
    --http 127.0.0.1:0 --duration $((duration + 4)) > "$dir/view.log" 2>&1 &
  view=$!
  for _ in $(seq 100); do grep -q 'http://' "$dir/view.log" && break; sleep 0.05; done
  addr=$(sed -nE 's|.*http://([^/]+)/.*|\1|p' "$dir/view.log" | head -1)
  python3 "$dir/../ws_reader.py" "$addr" "$((duration - 1))" > "$dir/reader.json" 2>&1 &
  reader=$!
fi
wait "$master" || true
# Both variants end alike: the slave outlives the master by 2 s (its HOLD on losing the master
# is in every run's summary), then stops.
sleep 2
if [ "$variant" = view ]; then
  awk -v hz="$(getconf CLK_TCK)" '{print ($14 + $15) / hz}' "/proc/$view/stat" > "$dir/view.cpu_s" || true
  wait "$reader" || true
  kill -TERM "$view" 2>/dev/null || true
  wait "$view" 2>/dev/null || true
fi
kill -TERM "$slave" 2>/dev/null || true
wait "$slave" 2>/dev/null || true
ROUND
chmod +x "$out/round.sh"

# A WebSocket client with Python's standard library: the handshake, then it reads every frame
# for the given seconds and prints how many it read.
cat > "$out/ws_reader.py" <<'PY'
import base64, json, os, socket, sys, time
host, port = sys.argv[1].rsplit(":", 1)
secs = float(sys.argv[2])
s = socket.create_connection((host, int(port)), timeout=10)
key = base64.b64encode(os.urandom(16)).decode()
s.sendall(("GET /ws HTTP/1.1\r\nHost: %s\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           "Sec-WebSocket-Key: %s\r\nSec-WebSocket-Version: 13\r\n\r\n" % (sys.argv[1], key)).encode())
buf = b""
while b"\r\n\r\n" not in buf:
    buf += s.recv(4096)
head, buf = buf.split(b"\r\n\r\n", 1)
assert b" 101 " in head.split(b"\r\n")[0], head
def need(n):
    global buf
    while len(buf) < n:
        chunk = s.recv(65536)
        if not chunk:
            raise EOFError
        buf += chunk
frames = nbytes = 0
end = time.monotonic() + secs
try:
    while time.monotonic() < end:
        need(2)
        n = buf[1] & 0x7F
        off = 2
        if n == 126:
            need(4); n = int.from_bytes(buf[2:4], "big"); off = 4
        elif n == 127:
            need(10); n = int.from_bytes(buf[2:10], "big"); off = 10
        need(off + n)
        buf = buf[off + n:]
        frames += 1
        nbytes += n
except (EOFError, OSError):
    pass
print(json.dumps({"messages": frames, "bytes": nbytes, "seconds": secs}))
PY

for round in $(seq 1 "$rounds"); do
  for v in none view; do
    dir="$out/r$round-$v"
    mkdir -p "$dir"
    echo "view-cost: round $round/$rounds, $v ($(date -u +%T))" >&2
    "$bin/noisy-host" run --profile quiet --report "$dir/probe.json" -- \
      "$out/round.sh" "$bin" "$dir" "$v" "$duration" > "$dir/run.log" 2>&1 \
      || echo "view-cost: r$round-$v FAILED (see $dir/run.log)" >&2
  done
done
echo "view-cost: done in $out" >&2
