# Stand-in for postgres:15 built from Debian's postgresql-15 on the stand-in base: test tooling for
# a machine without an image registry. It takes the official image's interface: POSTGRES_USER,
# POSTGRES_PASSWORD and POSTGRES_DB create the role and database on the first start, the data
# directory is /var/lib/postgresql/data, pg_isready is on PATH, the server listens on 5432.
ARG BASE
FROM ${BASE}
# Debian's package would create and start a cluster of its own at install time; this image creates
# its cluster at the first start, in the volume.
RUN mkdir -p /etc/postgresql-common/createcluster.d \
    && echo 'create_main_cluster = false' > /etc/postgresql-common/createcluster.d/no-main.conf \
    && apt-get update -q \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends postgresql-15 \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin \
    && mkdir -p /var/lib/postgresql/data /var/run/postgresql \
    && chown postgres:postgres /var/lib/postgresql/data /var/run/postgresql \
    && chmod 700 /var/lib/postgresql/data
COPY entrypoint.sh /usr/local/bin/docker-entrypoint.sh
# A named volume takes the owner and mode of the image's directory, so no root step is needed.
USER postgres
ENV PATH=/usr/lib/postgresql/15/bin:$PATH \
    PGDATA=/var/lib/postgresql/data
EXPOSE 5432
STOPSIGNAL SIGINT
ENTRYPOINT ["docker-entrypoint.sh"]
CMD ["postgres"]
