#!/usr/bin/env bash
# Build the images from local material only: the release binaries and the shared libraries
# `ldd` says they need, FROM scratch.
#   manip-teleop/station:latest   master-station, slave-station
#   manip-teleop/relay:latest     teleop-relay (its presets are built into the binary)
#
#   docker/build.sh              # cargo build --release, assemble the contexts, docker build
#   SKIP_CARGO=1 docker/build.sh # reuse the binaries already in target/release
#   IMAGE=name:tag RELAY_IMAGE=name:tag docker/build.sh
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
image="${IMAGE:-manip-teleop/station:latest}"
relay_image="${RELAY_IMAGE:-manip-teleop/relay:latest}"

if [[ -z "${SKIP_CARGO:-}" ]]; then
    (cd "$root" && cargo build --release -p master-station -p slave-station -p teleop-relay)
fi

# assemble DOCKERFILE CONTEXT BINARY...: the context of an image holding BINARY... and their
# libraries.
assemble() {
    local dockerfile="$1" ctx="$2"; shift 2
    rm -rf "$ctx"
    mkdir -p "$ctx/rootfs/usr/local/bin" "$ctx/rootfs/etc" "$ctx/rootfs/tmp"
    chmod 1777 "$ctx/rootfs/tmp"
    local b src
    for b in "$@"; do
        src="$target/release/$b"
        [[ -x "$src" ]] || { echo "build.sh: $src missing" >&2; exit 1; }
        # Debug info makes the binaries ~135 MB each; the symbol table is kept for backtraces.
        objcopy --strip-debug "$src" "$ctx/rootfs/usr/local/bin/$b"
        if ldd "$src" | grep -q 'not found'; then
            echo "build.sh: unresolved shared library of $b" >&2; exit 1
        fi
    done
    # Every library ldd resolves (plus the loader), copied with symlinks followed, to the
    # path ldd printed (e.g. /lib/x86_64-linux-gnu/libc.so.6, /lib64/ld-linux-x86-64.so.2).
    local libs lib
    libs="$(for b in "$@"; do ldd "$target/release/$b"; done |
        awk '/=> \//{print $3} /^[[:space:]]*\/[^ ]+ \(/{print $1}' | sort -u)"
    for lib in $libs; do
        mkdir -p "$ctx/rootfs$(dirname "$lib")"
        cp -L "$lib" "$ctx/rootfs$lib"
    done
    # Name resolution: files (/etc/hosts) then DNS (Docker's embedded server via resolv.conf).
    printf 'hosts: files dns\n' > "$ctx/rootfs/etc/nsswitch.conf"
    cp "$here/$dockerfile" "$ctx/Dockerfile"
    echo "build.sh: context $ctx:"
    (cd "$ctx/rootfs" && find . -type f -exec ls -l {} + | awk '{printf "  %10d %s\n", $5, $9}')
}

# Legacy builder or BuildKit both work: FROM scratch pulls nothing. No `# syntax=` line,
# which would make BuildKit fetch a frontend image.
assemble Dockerfile "$target/docker-context" master-station slave-station
docker build --pull=false -t "$image" "$target/docker-context"
assemble Dockerfile.relay "$target/docker-context-relay" teleop-relay
docker build --pull=false -t "$relay_image" "$target/docker-context-relay"
docker image ls "$image"
docker image ls "$relay_image"
