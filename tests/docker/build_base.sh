#!/usr/bin/env bash
# Build a local stand-in for the Dockerfile's base image (python:3.11-slim) when no image
# registry is reachable: a Debian bookworm minbase root file system (its python3 is 3.11) with
# a venv on PATH, so `python` and `pip` behave as in python:3.11-slim.
#
# The stand-in is test tooling only; the Dockerfile always names the real base. pip inside a
# build reaches the package index only with this host's CA bundle (and index URL, if one is
# configured): they go into the stand-in's /etc/pip.conf, a file of the base, so neither an
# environment variable nor a layer of the service image carries them.
#
# Usage: bash tests/docker/build_base.sh [TAG]     (TAG defaults to python:3.11-slim)
# Cached by tag: nothing is done when TAG already exists. Set AQF_STANDIN_REBUILD=1 to rebuild.
set -euo pipefail

TAG="${1:-python:3.11-slim}"
ROOTFS_TAG="aqf-standin/debian-bookworm-minbase:latest"
SUITE=bookworm

log() { printf '[build_base %s] %s\n' "$(date +%T)" "$*" >&2; }

if [[ "${AQF_STANDIN_REBUILD:-0}" != 1 ]] && docker image inspect "$TAG" >/dev/null 2>&1; then
    log "$TAG exists; nothing to do"
    exit 0
fi
command -v debootstrap >/dev/null || { log "debootstrap is not installed"; exit 1; }

# The Debian mirror this machine's apt uses (deb822 or one-line format), else deb.debian.org.
debian_mirror() {
    local uri
    uri=$(grep -hsE '^URIs:' /etc/apt/sources.list.d/*.sources | awk '{print $2}' | grep -E '/debian/?$' | head -n 1 || true)
    if [[ -z "$uri" ]]; then
        uri=$(grep -hsE '^deb[[:space:]]' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
              | awk '{print $2}' | grep -E '/debian/?$' | head -n 1 || true)
    fi
    echo "${uri:-http://deb.debian.org/debian}"
}

# The host pip's CA bundle and index URL (environment first, then pip's configuration).
host_pip_setting() {
    local env_name=$1 key=$2 value=${!1:-}
    if [[ -z "$value" ]] && command -v pip >/dev/null; then
        value=$(pip config get "global.$key" 2>/dev/null || true)
    fi
    echo "$value"
}

work=$(mktemp -d /tmp/aqf-standin.XXXXXX)
trap 'rm -rf "$work"' EXIT

if ! docker image inspect "$ROOTFS_TAG" >/dev/null 2>&1 || [[ "${AQF_STANDIN_REBUILD:-0}" == 1 ]]; then
    mirror=$(debian_mirror)
    log "debootstrap $SUITE from $mirror"
    t0=$SECONDS
    debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
        "$SUITE" "$work/rootfs" "$mirror" > "$work/debootstrap.log" 2>&1 \
        || { tail -n 30 "$work/debootstrap.log" >&2; exit 1; }
    log "debootstrap took $((SECONDS - t0)) s"
    t0=$SECONDS
    # apt lists and caches are not wanted in the image.
    rm -rf "$work"/rootfs/var/lib/apt/lists/* "$work"/rootfs/var/cache/apt/*.bin
    tar -C "$work/rootfs" -c . | docker import - "$ROOTFS_TAG" >/dev/null
    rm -rf "$work/rootfs"
    log "docker import took $((SECONDS - t0)) s"
fi

t0=$SECONDS
ctx="$work/context"
mkdir -p "$ctx"
cert=$(host_pip_setting PIP_CERT cert)
index_url=$(host_pip_setting PIP_INDEX_URL index-url)
{
    echo "[global]"
    if [[ -n "$cert" && -f "$cert" ]]; then
        cp "$cert" "$ctx/host-ca.pem"
        echo "cert = /etc/ssl/certs/aqf-standin-host-ca.pem"
    else
        : > "$ctx/host-ca.pem"
    fi
    # Only a network index is usable inside a build (file:// paths of the host are not there).
    if [[ "$index_url" == http://* || "$index_url" == https://* ]]; then
        echo "index-url = $index_url"
    fi
} > "$ctx/pip.conf"
cat > "$ctx/Dockerfile" <<DOCKERFILE
FROM $ROOTFS_TAG
COPY host-ca.pem /etc/ssl/certs/aqf-standin-host-ca.pem
COPY pip.conf /etc/pip.conf
RUN python3 -m venv /usr/local/python && /usr/local/python/bin/pip --version
ENV PATH=/usr/local/python/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \\
    LANG=C.UTF-8
LABEL org.aqf-thermometry.stand-in="debian-bookworm-minbase with a venv; not python:3.11-slim"
CMD ["python3"]
DOCKERFILE
docker build -q -t "$TAG" "$ctx" >/dev/null
log "stand-in image $TAG built in $((SECONDS - t0)) s"
