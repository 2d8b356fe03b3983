# Sourced by run-pair.sh and run-relay-pair.sh: `compose_setup NAME PROJECT FILE` picks
# `docker compose` (v2) or `docker-compose` (v1), defines `dc` (compose on FILE as PROJECT)
# and `cleanup` (compose down, also on exit), and builds the images unless SKIP_BUILD is set.
compose_setup() {
    local name="$1"
    compose_project="$2"
    compose_file="$3"
    if docker compose version >/dev/null 2>&1; then
        compose=(docker compose)
    elif command -v docker-compose >/dev/null; then
        compose=(docker-compose)
    else
        echo "$name: neither 'docker compose' nor 'docker-compose' found" >&2; exit 2
    fi
    trap cleanup EXIT INT TERM
    if [[ -z "${SKIP_BUILD:-}" ]]; then
        "$(dirname "${BASH_SOURCE[0]}")/build.sh"
    fi
}
# COMPOSE_OVERRIDE (optional): a second compose file laid over FILE (e.g. compose.secure.yml).
dc() {
    "${compose[@]}" -p "$compose_project" -f "$compose_file" \
        ${COMPOSE_OVERRIDE:+-f "$COMPOSE_OVERRIDE"} "$@"
}
cleanup() { dc down --volumes --remove-orphans >/dev/null 2>&1 || true; }
