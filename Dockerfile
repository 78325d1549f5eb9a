# aqf-thermometry REST service on the embedded default (SQLite in /data, local worker pool).
# Build:  docker build -t aqf-thermometry .
# Run:    docker run -d --name aqf -p 127.0.0.1:8000:8000 -v aqf-data:/data aqf-thermometry
# PostgreSQL instead of SQLite:  -e AQF_DATABASE_URL=postgresql+psycopg://user:pass@db:5432/aqf
#
# Pin the base by digest for reproducible builds: look the digest up with
#   docker buildx imagetools inspect python:3.11-slim     (or: docker pull python:3.11-slim &&
#   docker image inspect --format '{{index .RepoDigests 0}}' python:3.11-slim)
# and write every FROM line as  FROM python:3.11-slim@sha256:<digest>  (the tag alone moves with
# each Debian and Python patch release).
#
# Stages: `deps` installs the service's dependencies into a virtual environment (a layer keyed on
# the dependency list alone, so a change of the code does not reinstall numpy/scipy/numba); `wheel`
# builds the project's wheel; the runtime stage copies the environment, installs the wheel
# offline, compiles the kernels, and only then adds the optional dependency groups. Every layer
# up to the compiled kernels is the same for every AQF_EXTRAS, so building the default image and
# the compose stack's (AQF_EXTRAS=celery) compiles the kernels once. The runtime image has no pip
# cache, no source tree, no build tools and no pip inside the environment; every dependency is
# a binary wheel, so no stage needs a compiler.

# The requirement lists alone, so that the dependency layers below are rebuilt only when the
# dependencies change, not for any other edit of pyproject.toml: requirements.txt (the
# service's own) and extras.txt (the optional groups).
# AQF_EXTRAS: the optional dependency groups to install, comma-separated; docker-compose.yml
# builds with "celery" (Celery with its Redis and AMQP clients, and psycopg).
FROM python:3.11-slim AS requirements
ARG AQF_EXTRAS=postgres
WORKDIR /src
COPY pyproject.toml ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; extras = [d for e in '${AQF_EXTRAS}'.split(',') if e for d in p['optional-dependencies'][e]]; open('requirements.txt', 'w').write('\n'.join(p['dependencies']) + '\n'); open('extras.txt', 'w').write('\n'.join(extras) + '\n')"

FROM python:3.11-slim AS deps
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv --without-pip /opt/aqf
COPY --from=requirements /src/requirements.txt /tmp/requirements.txt
# The third-party test suites (~70 MB) are never imported by the service.
RUN pip --python /opt/aqf/bin/python install -r /tmp/requirements.txt \
    && find /opt/aqf/lib -type d -name tests -prune -exec rm -rf {} +

FROM python:3.11-slim AS wheel
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY aqf ./aqf
COPY app ./app
RUN pip wheel --no-deps --wheel-dir /wheels .


FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/aqf/bin:$PATH

RUN groupadd --gid 10001 aqf \
    && useradd --uid 10001 --gid aqf --home-dir /home/aqf --create-home aqf \
    && mkdir -p /data \
    && chown aqf:aqf /data

COPY --from=deps /opt/aqf /opt/aqf
COPY --from=wheel /wheels /tmp/wheels
RUN pip --python /opt/aqf/bin/python install --no-cache-dir --no-index --no-deps --disable-pip-version-check \
        /tmp/wheels/*.whl \
    && rm -rf /tmp/wheels

USER aqf
ENV AQF_DATABASE_URL=sqlite:////data/aqf.sqlite3 \
    NUMBA_CACHE_DIR=/home/aqf/.cache/numba
# Compile the numba kernels at build time, as the user and into the cache the service will read
# (the installed package directory is root-owned, so numba uses NUMBA_CACHE_DIR). A host whose
# CPU differs from the build machine's compiles once more at its first start and caches that.
RUN python -c "import aqf; aqf.warmup()"

# The optional groups of AQF_EXTRAS on top (they change neither numba nor the kernels' sources,
# so the cache above stays valid), then every module the service imports.
USER root
COPY --from=requirements /src/extras.txt /tmp/extras.txt
RUN pip --python /opt/aqf/bin/python install --no-cache-dir --disable-pip-version-check -r /tmp/extras.txt \
    && find /opt/aqf/lib -type d -name tests -prune -exec rm -rf {} + \
    && rm /tmp/extras.txt \
    && python -c "import aqf, app.cli, scipy.optimize, scipy.stats, numba, matplotlib.pyplot, psycopg"
USER aqf
WORKDIR /home/aqf
VOLUME ["/data"]
EXPOSE 8000

# Healthy means ready: the store answers and the worker pool is up (/readyz), which is what a
# dependent service waiting for this one needs; /healthz is liveness only.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]

CMD ["aqf", "serve", "--host", "0.0.0.0", "--port", "8000"]
