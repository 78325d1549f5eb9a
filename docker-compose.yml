# The scale-out topology: 2 API replicas and scalable Celery workers on one PostgreSQL
# database and one Redis broker (README, "Scaling out").
#
#   docker compose run --rm api aqf keys create --name pipeline   # once: builds the image, starts
#                                   # postgres and redis, prints the API key the replicas need (they bind 0.0.0.0)
#   docker compose up -d            # api x2 (127.0.0.1:8000-8001), worker x1, redis, postgres
#   docker compose up -d --scale worker=4     # more workers (each runs AQF_WORKERS processes)
#   docker compose up -d --build    # after an upgrade of the code: rebuild, then replace the containers
#
# Put a load balancer (or the client's own round robin) in front of the two API ports.
# Passwords here are placeholders: set POSTGRES_PASSWORD / AQF_DATABASE_URL for a real deployment.

x-aqf: &aqf
  build:
    context: .
    args:
      AQF_EXTRAS: celery
  image: aqf-thermometry:celery
  restart: unless-stopped
  environment: &aqf-env
    AQF_EXECUTOR: celery
    AQF_BROKER_URL: redis://redis:6379/0
    AQF_DATABASE_URL: postgresql+psycopg://aqf:aqf@postgres:5432/aqf
    AQF_LEASE_SECONDS: "30"
    AQF_MAX_ATTEMPTS: "3"
    AQF_CHUNK_SIZE: "25"
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy

services:
  postgres:
    # The major version the store is tested on (tests/test_compose.py, and the suite's own server).
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: aqf
      POSTGRES_PASSWORD: aqf
      POSTGRES_DB: aqf
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U aqf -d aqf"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7
    restart: unless-stopped
    # Messages are also kept in the store (jobs stay queued there); an empty broker after a
    # restart is refilled by the API replicas' sweepers, so Redis needs no persistence.
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  api:
    <<: *aqf
    command: ["aqf", "serve", "--host", "0.0.0.0", "--port", "8000"]
    deploy:
      replicas: 2
    # One host port per replica, on loopback (a load balancer on this host fronts them);
    # AQF_API_PORTS picks another range of two.
    ports:
      - "127.0.0.1:${AQF_API_PORTS:-8000-8001}:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]
      interval: 10s
      timeout: 5s
      start_period: 60s
      retries: 3

  worker:
    <<: *aqf
    command: ["aqf", "worker", "--concurrency", "2"]
    environment:
      <<: *aqf-env
      AQF_WORKERS: "2"
    # Warm shutdown: a worker finishes the chunk it runs; what it cannot finish in time
    # goes back to the queue when its leases expire.
    stop_grace_period: 60s
    # The probe is a Python process that imports the service and waits 3 s for the worker's answer
    # through the broker: 8-13 s on a busy 2-core host (measured), hence the 30 s timeout.
    healthcheck:
      test: ["CMD", "aqf", "worker", "--ping"]
      interval: 30s
      timeout: 30s
      start_period: 60s
      retries: 3

volumes:
  pgdata:
