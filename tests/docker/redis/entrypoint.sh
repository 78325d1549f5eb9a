#!/bin/sh
# Without a configuration file Redis starts in protected mode and refuses clients that are not on
# loopback; a container's clients are on the container network. The official image turns
# protected mode off at build time; the stand-in does it here, for redis-server commands only.
set -eu
if [ "${1:-}" = redis-server ]; then
    shift
    exec redis-server --protected-mode no "$@"
fi
exec "$@"
