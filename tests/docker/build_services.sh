#!/usr/bin/env bash
# Build local stand-ins for the images docker-compose.yml names for its Redis and PostgreSQL
# services, from Debian's packages (redis-server 7.0, postgresql-15) on the stand-in base of
# build_base.sh, for a machine without an image registry. Test tooling only: docker-compose.yml
# names the real images; tests/test_compose.py points the services at these tags.
#
# Usage: bash tests/docker/build_services.sh [redis|postgres]...      (both by default)
# Tags: aqf-standin/redis:7 and aqf-standin/postgres:15 (printed by `--tag NAME`).
# Cached by tag: an image whose tag exists is not rebuilt. Set AQF_STANDIN_REBUILD=1 to rebuild.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOTFS_TAG="aqf-standin/debian-bookworm-minbase:latest"

log() { printf '[build_services %s] %s\n' "$(date +%T)" "$*" >&2; }

tag_of() {
    case "$1" in
        redis) echo "aqf-standin/redis:7" ;;
        postgres) echo "aqf-standin/postgres:15" ;;
        *) log "unknown service $1 (redis or postgres)"; return 1 ;;
    esac
}

if [[ "${1:-}" == --tag ]]; then
    tag_of "$2"
    exit 0
fi

services=("$@")
((${#services[@]})) || services=(redis postgres)

if ! docker image inspect "$ROOTFS_TAG" >/dev/null 2>&1; then
    # build_base.sh makes the root file system image on its way to the Python stand-in.
    bash "$here/build_base.sh"
fi

for service in "${services[@]}"; do
    tag=$(tag_of "$service")
    if [[ "${AQF_STANDIN_REBUILD:-0}" != 1 ]] && docker image inspect "$tag" >/dev/null 2>&1; then
        log "$tag exists; nothing to do"
        continue
    fi
    t0=$SECONDS
    docker build -q --build-arg "BASE=$ROOTFS_TAG" \
        --label "org.aqf-thermometry.stand-in=Debian's packages on debian-bookworm-minbase" \
        -t "$tag" "$here/$service" >/dev/null
    log "stand-in image $tag built in $((SECONDS - t0)) s"
done
