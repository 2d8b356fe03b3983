# Sourced by run-relay-pair.sh, run-fault-pair.sh and netns-pair.sh: what they share in
# reading a relay preset and checking the relay's and the master's summaries.

# preset_delay_ms NAME: the fixed one-way delay of the shipped preset NAME, ms (its [link]
# delay_ms, 0 if it has none); exits 2 if there is no such preset.
preset_delay_ms() {
    local file
    file="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/tools/teleop-relay/presets/$1.toml"
    [[ -f "$file" ]] || { echo "$(basename "$0"): no preset $1" >&2; exit 2; }
    local ms
    ms="$(awk -F= '/^\[/{sec=$0} sec=="[link]" && $1 ~ /^delay_ms/ {gsub(/ /,"",$2); print $2}' \
        "$file")"
    echo "${ms:-0}"
}

# check WHAT JQ-EXPR FILE [JQ-ARGS...]: prints "ok: WHAT" if the expression holds on FILE,
# else "FAIL: WHAT" and sets fail=1.
check() {
    local what="$1" expr="$2" file="$3"; shift 3
    if jq -e "$@" "$expr" "$file" >/dev/null; then echo "ok: $what"; else echo "FAIL: $what"; fail=1; fi
}

# relay_checks RELAY.json MASTER.json DELAY_MS: the relay forwarded both ways with at least
# DELAY_MS (its own p50), and the master's round trip p50 is at least twice it (the link really
# is the relay's). Sets fail=1 on a failure.
relay_checks() {
    local r="$1" m="$2" ms="$3" dir
    for dir in up down; do
        check "the relay forwarded $dir with its $ms ms" \
            '.directions[$d].chunks_out > 0 and .directions[$d].delay_ms.p50 >= $ms' "$r" \
            --arg d "$dir" --argjson ms "$ms"
    done
    check "the master's round trip p50 is at least twice the relay's $ms ms" \
        '.link.latency_us.p50 >= 2000 * $ms' "$m" --argjson ms "$ms"
}
