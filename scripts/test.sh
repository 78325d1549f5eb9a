#!/usr/bin/env bash
# One command: set up .venv and run the whole test suite, in parallel over the machine's cores
# (pytest-xdist, at most 4 workers; tests/conftest.py groups what must stay in one worker).
# Serially: scripts/test.sh -n 0. Any other pytest argument is passed through.
# Starts the machine's PostgreSQL, Redis and RabbitMQ if they are installed but not running
# (the store and scale-out tests use them; under CI=true a missing server fails those tests).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
if command -v pg_ctlcluster >/dev/null 2>&1 && ! pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null; then
    pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -n 1)" main start || true
fi
if command -v redis-server >/dev/null 2>&1 && ! redis-cli -h 127.0.0.1 -p 6379 ping >/dev/null 2>&1; then
    mkdir -p /var/lib/redis /var/log/redis
    redis-server --daemonize yes --bind 127.0.0.1 -::1 --port 6379 --save "" --appendonly no \
        --dir /var/lib/redis --logfile /var/log/redis/ci.log || true
fi
if command -v rabbitmq-server >/dev/null 2>&1 && ! (exec 3<>/dev/tcp/127.0.0.1/5672) 2>/dev/null; then
    rabbitmq-server -detached || true
    for _ in $(seq 1 60); do  # RabbitMQ takes a few seconds to open its port
        (exec 3<>/dev/tcp/127.0.0.1/5672) 2>/dev/null && break
        sleep 1
    done
fi
set +e
.venv/bin/python -m pytest -n auto --maxprocesses=4 --dist loadgroup --no-loadscope-reorder "$@"
rc=$?
set -e
# pytest exits 5 when it collected no test: that is a failure of the suite, not a pass.
exit $rc
