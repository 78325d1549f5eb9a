"""The SQLAlchemy 2.0 store (sync engine; routes run in FastAPI's thread pool).

SQLite (default, WAL mode) and PostgreSQL work with the same code: only the URL changes.
"""

from __future__ import annotations

import base64
import json
import re
import secrets
import struct
import threading
import time
import zlib
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Iterable

from sqlalchemy import (
    JSON,
    Column,
    DateTime,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    and_,
    create_engine,
    delete,
    event,
    func,
    insert,
    inspect,
    literal,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import DBAPIError, IntegrityError

from .base import CANCELABLE_STATUSES, JOB_STATUSES, RUN_OUTCOMES, Claim, InvalidCursor, JobStore, NewJob, Outcome

JsonType = JSON().with_variant(JSONB(), "postgresql")

metadata = MetaData()

series_t = Table(
    "series", metadata,
    Column("id", String(32), primary_key=True),
    Column("owner", String(200), nullable=True, index=True),
    Column("subject_id", String(200), nullable=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("payload", JsonType, nullable=False),  # the series without its values
    # the values (Cel, NaN missing) as little-endian float64 bytes: a JSON list of a cohort's millions
    # of values costs seconds to write (and zlib as much again, for 24 % of the bytes of noisy
    # readings); NULL in a series stored before, whose payload holds them
    Column("values_data", LargeBinary, nullable=True),
)
configs_t = Table(
    "model_configs", metadata,
    Column("id", String(32), primary_key=True),
    Column("owner", String(200), nullable=True, index=True),
    Column("name", String(200), nullable=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("payload", JsonType, nullable=False),
)
batches_t = Table(
    "batches", metadata,
    Column("id", String(32), primary_key=True),
    Column("owner", String(200), nullable=True, index=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("total", Integer, nullable=False),
)
jobs_t = Table(
    "jobs", metadata,
    Column("id", String(32), primary_key=True),
    Column("owner", String(200), nullable=True, index=True),
    Column("batch_id", String(32), ForeignKey("batches.id"), nullable=True, index=True),
    Column("series_id", String(32), ForeignKey("series.id"), nullable=False),
    Column("config_id", String(32), ForeignKey("model_configs.id"), nullable=False),
    Column("status", String(16), nullable=False, index=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("started_at", DateTime(timezone=True), nullable=True),
    Column("finished_at", DateTime(timezone=True), nullable=True),
    Column("attempts", Integer, nullable=False, default=0),
    Column("error", JsonType, nullable=True),
    # the lease (see JobStore): who runs the job, until when, and the retry bookkeeping
    Column("worker_id", String(128), nullable=True, index=True),
    Column("lease_expires_at", DateTime(timezone=True), nullable=True),
    Column("heartbeat_at", DateTime(timezone=True), nullable=True),
    Column("not_before", DateTime(timezone=True), nullable=True),
    Column("dispatched_at", DateTime(timezone=True), nullable=True),
    Column("failure_reason", String(200), nullable=True),
    Index("ix_jobs_order", "created_at", "id"),
)
#: The columns a new series and a new job are written with (the others are NULL).
SERIES_WRITTEN = ("id", "owner", "subject_id", "created_at", "payload", "values_data")
JOBS_WRITTEN = ("id", "owner", "batch_id", "series_id", "config_id", "status", "created_at", "attempts",
                "dispatched_at")
#: Columns of the series table added after its first version (nullable; see SqlStore.initialize).
SERIES_COLUMNS = ("values_data",)
LEASE_COLUMNS = ("worker_id", "lease_expires_at", "heartbeat_at", "not_before", "dispatched_at", "failure_reason")
results_t = Table(
    "results", metadata,
    Column("job_id", String(32), ForeignKey("jobs.id"), primary_key=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("payload", JsonType, nullable=False),
)
# The per-sample arrays of a result, apart from the queryable summary: one zlib-compressed
# blob of little-endian float64 per job (see pack_arrays): lossless, about a quarter of the JSON.
result_arrays_t = Table(
    "result_arrays", metadata,
    Column("job_id", String(32), ForeignKey("jobs.id"), primary_key=True),
    Column("data", LargeBinary, nullable=False),
)
api_keys_t = Table(
    "api_keys", metadata,
    Column("id", String(32), primary_key=True),
    Column("name", String(200), nullable=False),
    Column("tenant", String(200), nullable=False),
    Column("secret_sha256", String(64), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("revoked_at", DateTime(timezone=True), nullable=True),
)
idempotency_t = Table(
    "idempotency_records", metadata,
    Column("owner", String(200), primary_key=True),
    Column("key", String(255), primary_key=True),
    Column("fingerprint", String(64), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("expires_at", DateTime(timezone=True), nullable=False, index=True),
    Column("status", Integer, nullable=True),  # None while the first request is in flight
    Column("headers", JSON, nullable=True),
    Column("body", LargeBinary, nullable=True),  # bytes as sent: a 4xx may quote input PostgreSQL's JSONB refuses
)

webhooks_t = Table(
    "webhooks", metadata,
    Column("target", String(80), primary_key=True),
    Column("url", String(2000), nullable=False),
    Column("state", String(16), nullable=False),
    Column("attempts", JsonType, nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
)

_id_lock = threading.Lock()
_last_us = 0


def new_id() -> str:
    """32 hex characters, sortable by creation time (microseconds, then random)."""
    global _last_us
    with _id_lock:
        us = time.time_ns() // 1000
        if us <= _last_us:
            us = _last_us + 1
        _last_us = us
    return f"{us:014x}{secrets.token_hex(9)}"


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _aware(t: datetime | None) -> datetime | None:
    if t is None:
        return None
    return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)


def _encode_cursor(created_at: datetime, id_: str) -> str:
    raw = json.dumps([created_at.isoformat(), id_]).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode_cursor(cursor: str) -> tuple[datetime, str]:
    """Raises InvalidCursor on a malformed cursor."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        t, i = json.loads(raw)
        if not (isinstance(i, str) and re.fullmatch("[0-9a-f]{32}", i)):  # the form of new_id()
            raise ValueError("not a record id")
        return _aware(datetime.fromisoformat(t)), i  # type: ignore[return-value]
    except Exception as e:
        raise InvalidCursor("malformed cursor") from e


#: The layout of a blob written by :func:`pack_arrays` (in its header); a blob whose header
#: is a bare list of names was written before the values were byte-shuffled.
ARRAYS_LAYOUT = "float64-byte-planes"


def pack_arrays(arrays: dict[str, Any]) -> bytes:
    """Named 1-d float arrays -> one blob: a JSON header of names and lengths, then the values.

    Values are little-endian float64 (NaN for a missing value, as numpy reads None), so the
    arrays read back are exactly the computed ones. They are stored as byte planes (the
    k-th byte of every value, then the (k+1)-th: the sign and exponent bytes of a day's
    temperatures repeat), then zlib level 1: of a one-day result that keeps 66 % of the
    bytes in 0.4 ms, where zlib alone at level 1 kept 77 % in 0.6 ms.
    """
    import numpy as np

    names, parts = [], []
    for name, values in arrays.items():
        a = np.asarray(values, dtype="<f8").ravel()
        names.append([name, int(a.size)])
        parts.append(a)
    header = json.dumps({"layout": ARRAYS_LAYOUT, "arrays": names}).encode()
    values = np.concatenate(parts) if parts else np.empty(0, dtype="<f8")
    planes = values.view(np.uint8).reshape(-1, 8).T.tobytes()
    return zlib.compress(struct.pack("<I", len(header)) + header + planes, 1)


def unpack_arrays(blob: bytes) -> dict[str, Any]:
    """The arrays of :func:`pack_arrays` (also of a blob written before the byte planes)."""
    import numpy as np

    raw = zlib.decompress(blob)
    (n,) = struct.unpack_from("<I", raw)
    header = json.loads(raw[4:4 + n])
    if isinstance(header, list):  # values one after the other, not in planes
        names, values = header, np.frombuffer(raw, dtype="<f8", offset=4 + n)
    else:
        names = header["arrays"]
        planes = np.frombuffer(raw, dtype=np.uint8, offset=4 + n).reshape(8, -1)
        values = np.ascontiguousarray(planes.T).view("<f8").ravel()
    out, pos = {}, 0
    for name, size in names:
        out[name] = values[pos:pos + size].astype(float)
        pos += size
    return out


def pack_values(values: Any) -> bytes:
    """A series' values (floats, None or NaN missing) as little-endian float64 bytes."""
    import numpy as np

    return np.asarray(values, dtype="<f8").tobytes()


def unpack_values(data: bytes) -> Any:
    import numpy as np

    return np.frombuffer(data, dtype="<f8").astype(float)


def values_list(values: Any) -> list[float | None]:
    """Float values as the JSON payload holds them: a list, None where missing (NaN)."""
    import numpy as np

    out = values.tolist()
    for i in np.flatnonzero(np.isnan(values)).tolist():  # the missing ones only: most series have few
        out[i] = None
    return out


class SqlStore(JobStore):
    def __init__(self, database_url: str, *, schema: str | None = None, echo: bool = False):
        url = make_url(database_url)
        if url.drivername in ("postgresql", "postgres"):  # the installed driver is psycopg 3
            url = url.set(drivername="postgresql+psycopg")
        self.url = url
        self.schema = schema
        # hide_parameters: a database error must not carry the row (subject ids, values) into a log
        kwargs: dict[str, Any] = {"echo": echo, "future": True, "hide_parameters": True}
        if self.url.get_backend_name() == "sqlite":
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
        else:
            kwargs["pool_pre_ping"] = True
        self.engine: Engine = create_engine(self.url, **kwargs)
        if schema:
            self.engine = self.engine.execution_options(schema_translate_map={None: schema})
        if self.url.get_backend_name() == "sqlite":
            event.listen(self.engine, "connect", _sqlite_pragmas)

    def reopen_arguments(self) -> dict[str, Any]:
        return {"database_url": self.url.render_as_string(hide_password=False), "schema": self.schema}

    @property
    def is_sqlite(self) -> bool:
        return self.url.get_backend_name() == "sqlite"

    # ------------------------------------------------------------------ lifecycle
    def initialize(self) -> None:
        if self.is_sqlite and self.url.database not in (None, "", ":memory:"):
            Path(self.url.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        if self.schema:
            with self.engine.begin() as c:
                c.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{self.schema}"'))
        metadata.create_all(self.engine)
        self._add_lease_columns()
        self._add_columns(series_t, SERIES_COLUMNS)
        if not self.is_sqlite:
            self._compress_values_with_lz4()

    def _compress_values_with_lz4(self) -> None:
        """PostgreSQL compresses a series' values (2.3 kB a subject-day, over its 2 kB threshold)
        with lz4 instead of pglz: the same bytes kept (a reading with three decimals: 2.1 kB a row
        either way; noisier values compress with neither), and the server's CPU for the inserts
        of a 10 000-subject batch, which its submission waits for, 0.42-0.47 s instead of
        0.52-0.62 s (docs/performance.md). Rows written before keep their compression; a server
        without lz4 (before PostgreSQL 14, or built without it) keeps pglz."""
        table = self._table_name(series_t)
        try:
            with self.engine.begin() as c:
                method = c.execute(text("SELECT attcompression FROM pg_attribute WHERE attrelid = "
                                        "CAST(:t AS regclass) AND attname = 'values_data'"), {"t": table}).scalar()
                if method != "l":
                    c.execute(text(f"ALTER TABLE {table} ALTER COLUMN values_data SET COMPRESSION lz4"))
        except DBAPIError:
            pass

    def _add_lease_columns(self) -> None:
        """A store created before leases existed gets the lease columns (all nullable)."""
        self._add_columns(jobs_t, LEASE_COLUMNS)

    def _add_columns(self, table_t: Table, names: tuple[str, ...]) -> None:
        """The nullable columns ``names`` of ``table_t`` that a store created by earlier code lacks, added."""
        have = {c["name"] for c in inspect(self.engine).get_columns(table_t.name, schema=self.schema)}
        missing = [c for c in names if c not in have]
        if not missing:
            return
        with self.engine.begin() as c:
            for name in missing:
                col = table_t.c[name]
                ddl = col.type.compile(dialect=self.engine.dialect)
                table = self._table_name(table_t)
                c.execute(text(f"ALTER TABLE {table} ADD COLUMN {name} {ddl}"))

    def drop(self) -> None:
        """Drop every table (tests); with a schema, the schema too."""
        if self.schema:
            with self.engine.begin() as c:
                c.execute(text(f'DROP SCHEMA IF EXISTS "{self.schema}" CASCADE'))
        else:
            metadata.drop_all(self.engine)

    def ping(self) -> bool:
        try:
            with self.engine.connect() as c:
                c.execute(select(func.count()).select_from(batches_t).limit(1))
            return True
        except Exception:
            return False

    def dispose(self) -> None:
        self.engine.dispose()

    # ------------------------------------------------------------------ series / configs
    def create_series(self, payloads: list[dict[str, Any]], owner: str | None = None) -> list[dict[str, Any]]:
        """Store the series in one transaction; each payload's ``values`` go into the binary column."""
        with self.engine.begin() as c:
            return self._insert_series(c, payloads, owner, utcnow())

    def _insert_series(self, c: Any, payloads: list[dict[str, Any]], owner: str | None,
                       now: datetime) -> list[dict[str, Any]]:
        """The series rows written on the connection ``c`` (in its transaction); their records."""
        rows = ({"id": new_id(), "owner": owner, "subject_id": p.get("subject_id"), "created_at": now,
                 "payload": {k: v for k, v in p.items() if k != "values"},
                 "values_data": pack_values(p["values"])} for p in payloads)
        ids = self._write_rows(c, series_t, SERIES_WRITTEN, rows)
        return [dict(p, id=i, owner=owner, created_at=now) for p, i in zip(payloads, ids)]

    def _write_rows(self, c: Any, table: Table, columns: tuple[str, ...], rows: Iterable[dict[str, Any]]) -> list[Any]:
        """Insert ``rows`` (the ``columns`` of each; the others take their defaults) on ``c``; the
        first column of each row, in order.

        PostgreSQL gets them as one binary COPY, written while the rows are made, so the server
        stores the first rows while this process makes the next ones; it costs the client about
        a third of SQLAlchemy's multi-row INSERT (its per-row parameter processing) and the server
        less parsing (a 10 000-subject batch: see docs/performance.md). SQLite gets one
        prepared INSERT run over every row (:meth:`_execute_many`).
        """
        if self.is_sqlite:
            return self._execute_many(c, table, columns, rows)
        statement = f"COPY {self._table_name(table)} ({', '.join(columns)}) FROM STDIN (FORMAT BINARY)"
        firsts = []
        try:
            with c.connection.driver_connection.cursor() as cursor, cursor.copy(statement) as copy:
                copy.set_types([_copy_type(table.c[k]) for k in columns])
                for r in rows:
                    copy.write_row([r[k] for k in columns])
                    firsts.append(r[columns[0]])
        except Exception as e:  # as SQLAlchemy raises a driver error: IntegrityError etc., without the rows
            import psycopg

            if not isinstance(e, psycopg.Error):
                raise
            raise DBAPIError.instance(statement, None, e, psycopg.Error, hide_parameters=True,
                                      dialect=self.engine.dialect) from None
        return firsts

    @staticmethod
    def _series(r: Any) -> dict[str, Any]:
        out = dict(r.payload)
        if r.values_data is not None:  # else a series stored with its values in the payload
            out["values"] = values_list(unpack_values(r.values_data))
        out.update(id=r.id, owner=r.owner, created_at=_aware(r.created_at))
        return out

    def get_series(self, series_id: str, owner: str | None = None) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(_owned(select(series_t).where(series_t.c.id == series_id), series_t, owner)).first()
        return None if r is None else self._series(r)

    def create_config(self, payload: dict[str, Any], owner: str | None = None) -> dict[str, Any]:
        row = _config_row(payload, owner, utcnow())
        with self.engine.begin() as c:
            c.execute(insert(configs_t), [row])
        return self._config(row)

    @staticmethod
    def _config(r: Any) -> dict[str, Any]:
        r = dict(r._mapping) if hasattr(r, "_mapping") else dict(r)
        return {"id": r["id"], "owner": r["owner"], "name": r["name"], "created_at": _aware(r["created_at"]),
                "config": r["payload"]}

    def get_config(self, config_id: str, owner: str | None = None) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(_owned(select(configs_t).where(configs_t.c.id == config_id), configs_t, owner)).first()
        return None if r is None else self._config(r)

    # ------------------------------------------------------------------ jobs
    @staticmethod
    def _job(r: Any) -> dict[str, Any]:
        r = dict(r._mapping) if hasattr(r, "_mapping") else dict(r)
        for k in ("created_at", "started_at", "finished_at", "lease_expires_at", "heartbeat_at", "not_before",
                  "dispatched_at"):
            r[k] = _aware(r.get(k))
        return r

    def _table_name(self, table: Table) -> str:
        """The table's name in SQL written by hand (the schema's, if any)."""
        return f'"{self.schema}".{table.name}' if self.schema else table.name

    def _execute_many(self, c: Any, table: Table, columns: tuple[str, ...],
                      rows: Iterable[dict[str, Any]]) -> list[Any]:
        """SQLite: one prepared INSERT run over every row by the driver (``executemany``), each value
        converted by its column type's own bind processor, so that the stored values are those
        SQLAlchemy's INSERT stores; without its per-row statement work."""
        dialect = self.engine.dialect
        convert = [(k, table.c[k].type.dialect_impl(dialect).bind_processor(dialect)) for k in columns]
        firsts, params = [], []
        for r in rows:
            firsts.append(r[columns[0]])
            params.append(tuple(r[k] if f is None else f(r[k]) for k, f in convert))
        if params:
            c.exec_driver_sql(f"INSERT INTO {self._table_name(table)} ({', '.join(columns)}) "
                              f"VALUES ({', '.join('?' * len(columns))})", params)
        return firsts

    def create_jobs(self, specs: list[tuple[str, str]], batch: bool = False,
                    owner: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
        with self.engine.begin() as conn:
            return self._insert_jobs(conn, specs, batch, owner, utcnow())

    def _insert_jobs(self, conn: Any, specs: list[tuple[str, str]], batch: bool, owner: str | None,
                     now: datetime) -> tuple[str | None, list[dict[str, Any]]]:
        batch_id = new_id() if batch else None
        rows = [{"id": new_id(), "owner": owner, "batch_id": batch_id, "series_id": s, "config_id": c,
                 "status": "queued", "created_at": now, "started_at": None, "finished_at": None,
                 "attempts": 0, "error": None, "worker_id": None, "lease_expires_at": None, "heartbeat_at": None,
                 "not_before": None, "dispatched_at": now, "failure_reason": None} for s, c in specs]
        if batch:
            conn.execute(insert(batches_t), [{"id": batch_id, "owner": owner, "created_at": now, "total": len(rows)}])
        self._write_rows(conn, jobs_t, JOBS_WRITTEN, rows)
        return batch_id, rows

    def create_submission(self, series: list[dict[str, Any]], configs: list[dict[str, Any]], jobs: list[NewJob], *,
                          batch: bool, batch_callback_url: str | None = None,
                          owner: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
        """The new series and configs, the jobs, the batch and the webhooks, all in one transaction."""
        now = utcnow()
        with self.engine.begin() as c:
            series_ids = [r["id"] for r in self._insert_series(c, series, owner, now)]
            config_ids = []
            for payload in configs:
                row = _config_row(payload, owner, now)
                c.execute(insert(configs_t), [row])
                config_ids.append(row["id"])
            pairs = [(j.series if isinstance(j.series, str) else series_ids[j.series],
                      j.config if isinstance(j.config, str) else config_ids[j.config]) for j in jobs]
            batch_id, rows = self._insert_jobs(c, pairs, batch, owner, now)
            hooks = [(f"job:{r['id']}", j.callback_url) for j, r in zip(jobs, rows) if j.callback_url]
            if batch_id is not None and batch_callback_url:
                hooks.append((f"batch:{batch_id}", batch_callback_url))
            if hooks:
                c.execute(insert(webhooks_t), [_webhook_row(target, url, now) for target, url in hooks])
        return batch_id, rows

    def get_job(self, job_id: str, owner: str | None = None) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(_owned(select(jobs_t).where(jobs_t.c.id == job_id), jobs_t, owner)).first()
        return None if r is None else self._job(r)

    def list_jobs(self, *, status: str | None = None, batch_id: str | None = None, limit: int = 50,
                  cursor: str | None = None, owner: str | None = None) -> tuple[list[dict[str, Any]], str | None]:
        q = _owned(select(jobs_t), jobs_t, owner)
        if status is not None:
            q = q.where(jobs_t.c.status == status)
        if batch_id is not None:
            q = q.where(jobs_t.c.batch_id == batch_id)
        if cursor is not None:
            ct, cid = _decode_cursor(cursor)
            q = q.where(or_(jobs_t.c.created_at > ct, and_(jobs_t.c.created_at == ct, jobs_t.c.id > cid)))
        q = q.order_by(jobs_t.c.created_at, jobs_t.c.id).limit(limit + 1)
        with self.engine.connect() as c:
            rows = [self._job(r) for r in c.execute(q)]
        nxt = None
        if len(rows) > limit:
            rows = rows[:limit]
            nxt = _encode_cursor(rows[-1]["created_at"], rows[-1]["id"])
        return rows, nxt

    def claim(self, job_ids: list[str], worker_id: str, lease_seconds: float) -> list[Claim]:
        if not job_ids:
            return []
        now = utcnow()
        due = or_(jobs_t.c.not_before.is_(None), jobs_t.c.not_before <= now)
        claimed: dict[str, Claim] = {}
        with self.engine.begin() as c:
            for chunk in range(0, len(job_ids), _IN_CHUNK):
                r = c.execute(update(jobs_t).where(jobs_t.c.id.in_(job_ids[chunk:chunk + _IN_CHUNK]),
                                                   jobs_t.c.status == "queued", due)
                              .values(status="running", started_at=now, attempts=jobs_t.c.attempts + 1,
                                      worker_id=worker_id, heartbeat_at=now,
                                      lease_expires_at=now + timedelta(seconds=lease_seconds))
                              .returning(jobs_t.c.id, jobs_t.c.series_id, jobs_t.c.config_id))
                claimed.update((row[0], Claim(*row)) for row in r)
        return [claimed[j] for j in dict.fromkeys(job_ids) if j in claimed]

    def renew_leases(self, worker_id: str, lease_seconds: float) -> set[str]:
        now = utcnow()
        with self.engine.begin() as c:
            r = c.execute(update(jobs_t).where(jobs_t.c.worker_id == worker_id, jobs_t.c.status == "running")
                          .values(heartbeat_at=now, lease_expires_at=now + timedelta(seconds=lease_seconds))
                          .returning(jobs_t.c.id))
            return {row[0] for row in r}

    def finish_jobs(self, outcomes: list[Outcome], *, worker_id: str) -> list[bool]:
        for o in outcomes:
            if o.status not in RUN_OUTCOMES:
                raise ValueError(o.status)
        now = utcnow()
        ours = and_(jobs_t.c.status == "running", jobs_t.c.worker_id == worker_id)
        first = list({o.job_id: o for o in reversed(outcomes)}.values())  # one write per job: its first outcome
        with self.engine.begin() as c:
            finished = set()
            succeeded = [o.job_id for o in first if o.status == "succeeded"]
            for chunk in range(0, len(succeeded), _IN_CHUNK):  # every success in one update
                r = c.execute(update(jobs_t).where(jobs_t.c.id.in_(succeeded[chunk:chunk + _IN_CHUNK]), ours)
                              .values(status="succeeded", finished_at=now, error=None, lease_expires_at=None)
                              .returning(jobs_t.c.id))
                finished.update(row[0] for row in r)
            for o in first:
                if o.status == "failed":  # each with its own problem document
                    r = c.execute(update(jobs_t).where(jobs_t.c.id == o.job_id, ours)
                                  .values(status="failed", finished_at=now, error=o.error, lease_expires_at=None))
                    if r.rowcount == 1:
                        finished.add(o.job_id)
            written = [o for o in first if o.job_id in finished and o.status == "succeeded" and o.result is not None]
            if written:
                c.execute(insert(results_t), [{"job_id": o.job_id, "created_at": now, "payload": o.result}
                                              for o in written])
            packed = [{"job_id": o.job_id, "data": pack_arrays(o.arrays)} for o in written if o.arrays]
            if packed:
                c.execute(insert(result_arrays_t), packed)
            # not ours any more, or a replay of a completion that was written: ask the row
            others = list({o.job_id for o in outcomes} - finished)
            now_held: dict[str, tuple[str, str]] = {}
            for chunk in range(0, len(others), _IN_CHUNK):
                now_held.update((row[0], (row[1], row[2])) for row in c.execute(
                    select(jobs_t.c.id, jobs_t.c.status, jobs_t.c.worker_id)
                    .where(jobs_t.c.id.in_(others[chunk:chunk + _IN_CHUNK]))))
        written_status = {o.job_id: o.status for o in first if o.job_id in finished}
        return [written_status[o.job_id] == o.status if o.job_id in finished
                else now_held.get(o.job_id) == (o.status, worker_id) for o in outcomes]

    def cancel_job(self, job_id: str) -> str | None:
        # worker_id is set exactly while a job is running (cleared on re-queue), so the row
        # returned by the one update tells which of the two states it left.
        with self.engine.begin() as c:
            r = c.execute(update(jobs_t).where(jobs_t.c.id == job_id, jobs_t.c.status.in_(CANCELABLE_STATUSES))
                          .values(status="canceled", finished_at=utcnow(), lease_expires_at=None)
                          .returning(jobs_t.c.worker_id)).first()
        if r is None:
            return None
        return "queued" if r[0] is None else "running"

    def _retry_or_fail(self, c: Any, job_id: str, attempts: int, condition: Any, reason: str, *,
                       max_attempts: int, backoff_seconds: float, error: dict[str, Any]) -> str | None:
        now = utcnow()
        q = update(jobs_t).where(jobs_t.c.id == job_id, jobs_t.c.status == "running", condition)
        if attempts >= max_attempts:
            values: dict[str, Any] = dict(status="failed", finished_at=now, lease_expires_at=None,
                                          failure_reason=reason[:200], error=error)
        else:
            delay = backoff_seconds * 2 ** max(0, attempts - 1)
            values = dict(status="queued", worker_id=None, lease_expires_at=None, started_at=None,
                          dispatched_at=None, not_before=now + timedelta(seconds=delay), failure_reason=reason[:200])
        r = c.execute(q.values(**values))
        return values["status"] if r.rowcount == 1 else None

    def release_job(self, job_id: str, worker_id: str, reason: str, *, max_attempts: int,
                    backoff_seconds: float, error: dict[str, Any]) -> str | None:
        with self.engine.begin() as c:
            row = c.execute(select(jobs_t.c.attempts).where(jobs_t.c.id == job_id, jobs_t.c.status == "running",
                                                            jobs_t.c.worker_id == worker_id)).first()
            if row is None:
                return None
            return self._retry_or_fail(c, job_id, int(row[0]), jobs_t.c.worker_id == worker_id, reason,
                                       max_attempts=max_attempts, backoff_seconds=backoff_seconds, error=error)

    def requeue_expired(self, *, max_attempts: int, backoff_seconds: float,
                        error: dict[str, Any]) -> tuple[list[str], list[str]]:
        now = utcnow()
        expired = jobs_t.c.lease_expires_at < now
        requeued: list[str] = []
        failed: list[str] = []
        with self.engine.begin() as c:
            rows = c.execute(select(jobs_t.c.id, jobs_t.c.attempts, jobs_t.c.worker_id)
                             .where(jobs_t.c.status == "running", expired)).all()
            for job_id, attempts, holder in rows:
                # the same holder and a still-expired lease: a renewal in between wins
                new = self._retry_or_fail(c, job_id, int(attempts), and_(expired, jobs_t.c.worker_id == holder),
                                          "lease expired: the process running the job stopped renewing it",
                                          max_attempts=max_attempts, backoff_seconds=backoff_seconds, error=error)
                (requeued if new == "queued" else failed if new == "failed" else []).append(job_id)
        return requeued, failed

    def release_leases(self, worker_id: str) -> list[str]:
        with self.engine.begin() as c:
            r = c.execute(update(jobs_t).where(jobs_t.c.worker_id == worker_id, jobs_t.c.status == "running")
                          .values(status="queued", worker_id=None, lease_expires_at=None, started_at=None,
                                  dispatched_at=None, attempts=jobs_t.c.attempts - 1)
                          .returning(jobs_t.c.id))
            return [row[0] for row in r]

    def dispatchable_jobs(self, *, stale_seconds: float | None, limit: int = 1000) -> list[str]:
        now = utcnow()
        if stale_seconds is None:
            which = jobs_t.c.dispatched_at.is_(None)
        else:
            which = jobs_t.c.dispatched_at < now - timedelta(seconds=stale_seconds)
        q = (select(jobs_t.c.id).where(jobs_t.c.status == "queued", which,
                                       or_(jobs_t.c.not_before.is_(None), jobs_t.c.not_before <= now))
             .order_by(jobs_t.c.created_at, jobs_t.c.id).limit(limit))
        with self.engine.connect() as c:
            return [r[0] for r in c.execute(q)]

    def set_dispatched(self, job_ids: list[str], dispatched: bool = True) -> None:
        if not job_ids:
            return
        with self.engine.begin() as c:
            c.execute(update(jobs_t).where(jobs_t.c.id.in_(job_ids), jobs_t.c.status == "queued")
                      .values(dispatched_at=utcnow() if dispatched else None))

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(results_t.c.payload).where(results_t.c.job_id == job_id)).first()
        return None if r is None else r[0]

    def get_results(self, job_ids: list[str], owner: str | None = None) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        with self.engine.connect() as c:
            for chunk in range(0, len(job_ids), _IN_CHUNK):
                q = (select(results_t.c.job_id, results_t.c.payload)
                     .join(jobs_t, jobs_t.c.id == results_t.c.job_id)
                     .where(results_t.c.job_id.in_(job_ids[chunk:chunk + _IN_CHUNK])))
                out.update((r.job_id, r.payload) for r in c.execute(_owned(q, jobs_t, owner)))
        return out

    def get_series_many(self, series_ids: list[str], owner: str | None = None) -> dict[str, dict[str, Any]]:
        ids = list(dict.fromkeys(series_ids))
        out: dict[str, dict[str, Any]] = {}
        with self.engine.connect() as c:
            for chunk in range(0, len(ids), _IN_CHUNK):
                q = _owned(select(series_t).where(series_t.c.id.in_(ids[chunk:chunk + _IN_CHUNK])), series_t, owner)
                out.update((r.id, self._series(r)) for r in c.execute(q))
        return out

    def get_result_arrays(self, job_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(result_arrays_t.c.data).where(result_arrays_t.c.job_id == job_id)).first()
        return None if r is None else unpack_arrays(r[0])

    # ------------------------------------------------------------------ webhooks
    def set_webhook(self, target: str, url: str) -> None:
        with self.engine.begin() as c:
            c.execute(insert(webhooks_t), [_webhook_row(target, url, utcnow())])

    def claim_webhook(self, target: str) -> str | None:
        with self.engine.begin() as c:
            claimed = c.execute(update(webhooks_t).where(webhooks_t.c.target == target,
                                                         webhooks_t.c.state == "pending").values(state="sending"))
            if claimed.rowcount != 1:
                return None
            return c.execute(select(webhooks_t.c.url).where(webhooks_t.c.target == target)).scalar_one()

    def record_webhook(self, target: str, attempts: list[dict[str, Any]], *, done: bool) -> None:
        with self.engine.begin() as c:
            c.execute(update(webhooks_t).where(webhooks_t.c.target == target)
                      .values(attempts=attempts, **({"state": "done"} if done else {})))

    def get_webhook(self, target: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(webhooks_t).where(webhooks_t.c.target == target)).first()
        return None if r is None else {"url": r.url, "state": r.state, "attempts": r.attempts}

    def pending_webhooks(self, job_ids: list[str]) -> list[dict[str, Any]]:
        job_hook, batch_hook = webhooks_t.alias("job_hook"), webhooks_t.alias("batch_hook")
        out = []
        with self.engine.connect() as c:
            for chunk in range(0, len(job_ids), _IN_CHUNK):
                q = (select(jobs_t.c.id, jobs_t.c.status, jobs_t.c.batch_id, jobs_t.c.error,
                            (job_hook.c.state == "pending").label("job_hook"),
                            (batch_hook.c.state == "pending").label("batch_hook"))
                     .select_from(jobs_t
                                  .outerjoin(job_hook, job_hook.c.target == literal("job:") + jobs_t.c.id)
                                  .outerjoin(batch_hook, batch_hook.c.target == literal("batch:") + jobs_t.c.batch_id))
                     .where(jobs_t.c.id.in_(job_ids[chunk:chunk + _IN_CHUNK]),
                            or_(job_hook.c.state == "pending", batch_hook.c.state == "pending")))
                out.extend({**r._mapping, "job_hook": bool(r.job_hook), "batch_hook": bool(r.batch_hook)}
                           for r in c.execute(q))
        return out

    # ------------------------------------------------------------------ batches
    def get_batch(self, batch_id: str, owner: str | None = None) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            b = c.execute(_owned(select(batches_t).where(batches_t.c.id == batch_id), batches_t, owner)).first()
            if b is None:
                return None
            counts = dict(c.execute(select(jobs_t.c.status, func.count()).where(jobs_t.c.batch_id == batch_id)
                                    .group_by(jobs_t.c.status)).all())
        out = dict(b._mapping)
        out["created_at"] = _aware(out["created_at"])
        out["counts"] = {s: int(counts.get(s, 0)) for s in JOB_STATUSES}
        out["total"] = sum(out["counts"].values())  # jobs of an erased series are gone from the batch
        return out

    def count_jobs(self, *, status: str, owner: str | None = None) -> int:
        q = _owned(select(func.count()).select_from(jobs_t).where(jobs_t.c.status == status), jobs_t, owner)
        with self.engine.connect() as c:
            return int(c.execute(q).scalar_one())

    # ------------------------------------------------------------------ erasure and retention
    def delete_series(self, series_id: str, owner: str | None = None) -> list[str] | None:
        """Delete a series and everything derived from it; the ids of its jobs, or None if there is no such series."""
        with self.engine.begin() as c:
            if c.execute(_owned(select(series_t.c.id).where(series_t.c.id == series_id), series_t,
                                owner)).first() is None:
                return None
            return self._delete_series_where(c, series_t.c.id == series_id, owner)

    def purge_before(self, cutoff: datetime) -> int:
        """Delete every series created before ``cutoff`` with its jobs and results, and expired idempotency
        records; returns the number of series deleted."""
        with self.engine.begin() as c:
            n = int(c.execute(select(func.count()).select_from(series_t)
                              .where(series_t.c.created_at < cutoff)).scalar_one())
            self._delete_series_where(c, series_t.c.created_at < cutoff, None)
            c.execute(delete(idempotency_t).where(idempotency_t.c.expires_at < utcnow()))
        return n

    @staticmethod
    def _delete_series_where(c: Any, condition: Any, owner: str | None) -> list[str]:
        """Delete the series matching ``condition``, their jobs and results, the batches left
        without jobs, the webhook deliveries of those jobs and batches, and the stored
        responses of idempotent POSTs that name any of them (a replay would show the erased
        series' id and summary; the POST is then a new request)."""
        series_ids = [r[0] for r in c.execute(select(series_t.c.id).where(condition))]
        if not series_ids:
            return []
        matching = select(series_t.c.id).where(condition).scalar_subquery()
        jobs_of_series = select(jobs_t.c.id).where(jobs_t.c.series_id.in_(matching))
        job_ids = [r[0] for r in c.execute(jobs_of_series)]
        batch_ids = {r[0] for r in c.execute(select(jobs_t.c.batch_id).where(jobs_t.c.series_id.in_(matching),
                                                                             jobs_t.c.batch_id.is_not(None)))}
        for table in DERIVED_FROM_JOBS:
            c.execute(delete(table).where(table.c.job_id.in_(jobs_of_series)))
        c.execute(delete(jobs_t).where(jobs_t.c.series_id.in_(matching)))
        c.execute(delete(series_t).where(condition))
        emptied = [r[0] for r in c.execute(select(batches_t.c.id).where(
            batches_t.c.id.in_(batch_ids), ~select(jobs_t.c.id).where(jobs_t.c.batch_id == batches_t.c.id).exists()))
        ] if batch_ids else []
        if emptied:  # a batch left without jobs goes too
            c.execute(delete(batches_t).where(batches_t.c.id.in_(emptied)))
        targets = [f"job:{j}" for j in job_ids] + [f"batch:{b}" for b in emptied]
        for chunk in range(0, len(targets), _IN_CHUNK):
            c.execute(delete(webhooks_t).where(webhooks_t.c.target.in_(targets[chunk:chunk + _IN_CHUNK])))
        _delete_responses_naming(c, set(series_ids) | set(job_ids) | set(emptied), owner)
        return job_ids

    # ------------------------------------------------------------------ API keys
    def create_api_key(self, key_id: str, *, name: str, tenant: str, secret_sha256: str) -> dict[str, Any]:
        row = {"id": key_id, "name": name, "tenant": tenant, "secret_sha256": secret_sha256,
               "created_at": utcnow(), "revoked_at": None}
        with self.engine.begin() as c:
            c.execute(insert(api_keys_t), [row])
        return row

    def get_api_key(self, key_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(api_keys_t).where(api_keys_t.c.id == key_id)).first()
        return None if r is None else _key(r)

    def list_api_keys(self) -> list[dict[str, Any]]:
        with self.engine.connect() as c:
            return [_key(r) for r in c.execute(select(api_keys_t).order_by(api_keys_t.c.created_at))]

    def revoke_api_key(self, key_id: str) -> bool:
        with self.engine.begin() as c:
            r = c.execute(update(api_keys_t).where(api_keys_t.c.id == key_id, api_keys_t.c.revoked_at.is_(None))
                          .values(revoked_at=utcnow()))
            return r.rowcount == 1

    def count_active_api_keys(self) -> int:
        with self.engine.connect() as c:
            return int(c.execute(select(func.count()).select_from(api_keys_t)
                                 .where(api_keys_t.c.revoked_at.is_(None))).scalar_one())

    # ------------------------------------------------------------------ idempotency records
    def begin_idempotent(self, owner: str, key: str, fingerprint: str,
                         ttl_seconds: float) -> dict[str, Any] | None:
        """Claim ``key`` for a first request (None), or return the record already there.

        An expired record is replaced. The returned record has ``fingerprint`` and ``status``
        (None while the first request is in flight), ``headers`` and ``body`` once it is done.
        """
        now = utcnow()
        row = {"owner": owner, "key": key, "fingerprint": fingerprint, "created_at": now,
               "expires_at": datetime.fromtimestamp(now.timestamp() + ttl_seconds, timezone.utc),
               "status": None, "headers": None, "body": None}
        for _ in range(3):
            try:
                with self.engine.begin() as c:
                    c.execute(delete(idempotency_t).where(idempotency_t.c.owner == owner, idempotency_t.c.key == key,
                                                          idempotency_t.c.expires_at < now))
                    c.execute(insert(idempotency_t), [row])
                return None
            except IntegrityError:
                with self.engine.connect() as c:
                    r = c.execute(select(idempotency_t).where(idempotency_t.c.owner == owner,
                                                              idempotency_t.c.key == key)).first()
                if r is not None:
                    return dict(r._mapping)
        raise RuntimeError("idempotency record neither insertable nor readable")  # pragma: no cover

    def finish_idempotent(self, owner: str, key: str, *, status: int, headers: dict[str, str], body: bytes) -> None:
        with self.engine.begin() as c:
            c.execute(update(idempotency_t).where(idempotency_t.c.owner == owner, idempotency_t.c.key == key)
                      .values(status=status, headers=headers, body=body))

    def drop_idempotent(self, owner: str, key: str) -> None:
        with self.engine.begin() as c:
            c.execute(delete(idempotency_t).where(idempotency_t.c.owner == owner, idempotency_t.c.key == key))


#: Tables keyed by a job id that go when their job goes (erasure, retention).
DERIVED_FROM_JOBS: tuple[Table, ...] = (results_t, result_arrays_t)

#: Most values in one SQL IN list (SQLite's limit of bound parameters is 32766).
_IN_CHUNK = 1000
#: A record id of :func:`new_id` as it appears in a stored response body.
_ID_IN_BODY = re.compile(rb"[0-9a-f]{32}")


def _delete_responses_naming(c: Any, ids: set[str], owner: str | None) -> None:
    """Delete the idempotency records (of ``owner``; None: all) whose stored response names one of ``ids``."""
    q = select(idempotency_t.c.owner, idempotency_t.c.key, idempotency_t.c.body).where(
        idempotency_t.c.body.is_not(None))
    if owner is not None:
        q = q.where(idempotency_t.c.owner == owner)
    wanted = {i.encode("ascii") for i in ids}
    stale = [(r.owner, r.key) for r in c.execute(q) if wanted.intersection(_ID_IN_BODY.findall(bytes(r.body)))]
    for record_owner, key in stale:
        c.execute(delete(idempotency_t).where(idempotency_t.c.owner == record_owner, idempotency_t.c.key == key))


def _config_row(payload: dict[str, Any], owner: str | None, now: datetime) -> dict[str, Any]:
    return {"id": new_id(), "owner": owner, "name": payload.get("name"), "created_at": now, "payload": payload}


def _webhook_row(target: str, url: str, now: datetime) -> dict[str, Any]:
    """A registered callback: pending, not tried yet."""
    return {"target": target, "url": url, "state": "pending", "attempts": [], "created_at": now}


#: The PostgreSQL type a binary COPY sends each kind of column as (varchar takes text's binary form).
_COPY_TYPES: tuple[tuple[type, str], ...] = ((String, "text"), (Integer, "int4"), (DateTime, "timestamptz"),
                                             (LargeBinary, "bytea"), (JSON, "jsonb"))


def _copy_type(column: Column) -> str:
    return next(name for kind, name in _COPY_TYPES if isinstance(column.type, kind))


def _owned(query: Any, table: Table, owner: str | None) -> Any:
    """``query`` restricted to the records of ``owner`` (None: every owner, for the executor and the CLI)."""
    return query if owner is None else query.where(table.c.owner == owner)


def _key(r: Any) -> dict[str, Any]:
    out = dict(r._mapping)
    for k in ("created_at", "revoked_at"):
        out[k] = _aware(out[k])
    return out


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()
