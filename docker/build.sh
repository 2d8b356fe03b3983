#!/usr/bin/env bash
# Build the station image `manip-teleop/station:latest` from local material only:
# the release binaries, the shared libraries `ldd` says they need, FROM scratch.
#
#   docker/build.sh              # cargo build --release, assemble the context, docker build
#   SKIP_CARGO=1 docker/build.sh # reuse the binaries already in target/release
#   IMAGE=name:tag docker/build.sh
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
image="${IMAGE:-manip-teleop/station:latest}"
ctx="$target/docker-context"
bins=(master-station slave-station)

if [[ -z "${SKIP_CARGO:-}" ]]; then
    (cd "$root" && cargo build --release -p master-station -p slave-station)
fi

rm -rf "$ctx"
mkdir -p "$ctx/rootfs/usr/local/bin" "$ctx/rootfs/etc" "$ctx/rootfs/tmp"
chmod 1777 "$ctx/rootfs/tmp"

for b in "${bins[@]}"; do
    src="$target/release/$b"
    [[ -x "$src" ]] || { echo "build.sh: $src missing" >&2; exit 1; }
    # Debug info makes the binaries ~135 MB each; the symbol table is kept for backtraces.
    objcopy --strip-debug "$src" "$ctx/rootfs/usr/local/bin/$b"
done

# Every library ldd resolves (plus the loader), copied with symlinks followed, to the path
# ldd printed (e.g. /lib/x86_64-linux-gnu/libc.so.6, /lib64/ld-linux-x86-64.so.2).
libs="$(for b in "${bins[@]}"; do ldd "$target/release/$b"; done |
    awk '/=> \//{print $3} /^[[:space:]]*\/[^ ]+ \(/{print $1}' | sort -u)"
for lib in $libs; do
    mkdir -p "$ctx/rootfs$(dirname "$lib")"
    cp -L "$lib" "$ctx/rootfs$lib"
done
if ldd "$target/release/slave-station" | grep -q 'not found'; then
    echo "build.sh: unresolved shared library" >&2; exit 1
fi

# Name resolution: files (/etc/hosts) then DNS (Docker's embedded server via resolv.conf).
printf 'hosts: files dns\n' > "$ctx/rootfs/etc/nsswitch.conf"

cp "$here/Dockerfile" "$ctx/Dockerfile"
echo "build.sh: context $ctx:"
(cd "$ctx/rootfs" && find . -type f -exec ls -l {} + | awk '{printf "  %10d %s\n", $5, $9}')

# Legacy builder or BuildKit both work: FROM scratch pulls nothing. No `# syntax=` line,
# which would make BuildKit fetch a frontend image.
docker build --pull=false -t "$image" "$ctx"
docker image ls "$image"
