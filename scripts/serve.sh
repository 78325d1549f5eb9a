#!/usr/bin/env bash
# One command: set up .venv and run the service on the embedded default
# (SQLite job store under ./aqf-data, in-process worker pool) on port 8000.
# On a loopback address the embedded default runs without API keys (AQF_AUTH=disabled, one
# tenant, a warning at start) unless AQF_AUTH is set; any other address needs keys.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
host="${AQF_HOST:-127.0.0.1}"
case "$host" in
    127.*|localhost|::1) export AQF_AUTH="${AQF_AUTH:-disabled}" ;;
esac
exec .venv/bin/aqf serve --host "$host" --port "${AQF_PORT:-8000}" "$@"
