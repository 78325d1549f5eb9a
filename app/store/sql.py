"""The SQLAlchemy 2.0 store (sync engine; routes run in FastAPI's thread pool).

SQLite (default, WAL mode) and PostgreSQL work with the same code: only the URL changes.
"""

from __future__ import annotations

import base64
import json
import secrets
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    Column,
    DateTime,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    and_,
    create_engine,
    event,
    func,
    insert,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import Engine, make_url

from .base import CANCELABLE_STATUSES, JOB_STATUSES, RUN_OUTCOMES, InvalidCursor, JobStore

JsonType = JSON().with_variant(JSONB(), "postgresql")

metadata = MetaData()

series_t = Table(
    "series", metadata,
    Column("id", String(32), primary_key=True),
    Column("owner", String(200), nullable=True, index=True),
    Column("subject_id", String(200), nullable=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("payload", JsonType, nullable=False),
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
    Index("ix_jobs_order", "created_at", "id"),
)
results_t = Table(
    "results", metadata,
    Column("job_id", String(32), ForeignKey("jobs.id"), primary_key=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("payload", JsonType, nullable=False),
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
        return _aware(datetime.fromisoformat(t)), str(i)  # type: ignore[return-value]
    except Exception as e:
        raise InvalidCursor("malformed cursor") from e


class SqlStore(JobStore):
    def __init__(self, database_url: str, *, schema: str | None = None, echo: bool = False):
        url = make_url(database_url)
        if url.drivername in ("postgresql", "postgres"):  # the installed driver is psycopg 3
            url = url.set(drivername="postgresql+psycopg")
        self.url = url
        self.schema = schema
        kwargs: dict[str, Any] = {"echo": echo, "future": True}
        if self.url.get_backend_name() == "sqlite":
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
        else:
            kwargs["pool_pre_ping"] = True
        self.engine: Engine = create_engine(self.url, **kwargs)
        if schema:
            self.engine = self.engine.execution_options(schema_translate_map={None: schema})
        if self.url.get_backend_name() == "sqlite":
            event.listen(self.engine, "connect", _sqlite_pragmas)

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
        now = utcnow()
        rows = [{"id": new_id(), "owner": owner, "subject_id": p.get("subject_id"), "created_at": now, "payload": p}
                for p in payloads]
        with self.engine.begin() as c:
            c.execute(insert(series_t), rows)
        return [self._series(r) for r in rows]

    @staticmethod
    def _series(r: Any) -> dict[str, Any]:
        r = dict(r._mapping) if hasattr(r, "_mapping") else dict(r)
        out = dict(r["payload"])
        out.update(id=r["id"], owner=r["owner"], created_at=_aware(r["created_at"]))
        return out

    def get_series(self, series_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(series_t).where(series_t.c.id == series_id)).first()
        return None if r is None else self._series(r)

    def create_config(self, payload: dict[str, Any], owner: str | None = None) -> dict[str, Any]:
        row = {"id": new_id(), "owner": owner, "name": payload.get("name"), "created_at": utcnow(), "payload": payload}
        with self.engine.begin() as c:
            c.execute(insert(configs_t), [row])
        return self._config(row)

    @staticmethod
    def _config(r: Any) -> dict[str, Any]:
        r = dict(r._mapping) if hasattr(r, "_mapping") else dict(r)
        return {"id": r["id"], "owner": r["owner"], "name": r["name"], "created_at": _aware(r["created_at"]),
                "config": r["payload"]}

    def get_config(self, config_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(configs_t).where(configs_t.c.id == config_id)).first()
        return None if r is None else self._config(r)

    # ------------------------------------------------------------------ jobs
    @staticmethod
    def _job(r: Any) -> dict[str, Any]:
        r = dict(r._mapping) if hasattr(r, "_mapping") else dict(r)
        for k in ("created_at", "started_at", "finished_at"):
            r[k] = _aware(r.get(k))
        return r

    def create_jobs(self, specs: list[tuple[str, str]], batch: bool = False,
                    owner: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
        now = utcnow()
        batch_id = new_id() if batch else None
        rows = [{"id": new_id(), "owner": owner, "batch_id": batch_id, "series_id": s, "config_id": c,
                 "status": "queued", "created_at": now, "started_at": None, "finished_at": None,
                 "attempts": 0, "error": None} for s, c in specs]
        with self.engine.begin() as conn:
            if batch:
                conn.execute(insert(batches_t), [{"id": batch_id, "owner": owner, "created_at": now,
                                                   "total": len(rows)}])
            if rows:
                conn.execute(insert(jobs_t), rows)
        return batch_id, [self._job(r) for r in rows]

    def get_job(self, job_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(jobs_t).where(jobs_t.c.id == job_id)).first()
        return None if r is None else self._job(r)

    def list_jobs(self, *, status: str | None = None, batch_id: str | None = None, limit: int = 50,
                  cursor: str | None = None) -> tuple[list[dict[str, Any]], str | None]:
        q = select(jobs_t)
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

    def claim_job(self, job_id: str) -> bool:
        with self.engine.begin() as c:
            r = c.execute(update(jobs_t).where(jobs_t.c.id == job_id, jobs_t.c.status == "queued")
                          .values(status="running", started_at=utcnow(), attempts=jobs_t.c.attempts + 1))
            return r.rowcount == 1

    def finish_job(self, job_id: str, status: str, *, result: dict[str, Any] | None = None,
                   error: dict[str, Any] | None = None) -> bool:
        if status not in RUN_OUTCOMES:
            raise ValueError(status)
        now = utcnow()
        with self.engine.begin() as c:
            r = c.execute(update(jobs_t).where(jobs_t.c.id == job_id, jobs_t.c.status == "running")
                          .values(status=status, finished_at=now, error=error))
            if r.rowcount != 1:
                return False
            if status == "succeeded" and result is not None:
                c.execute(insert(results_t), [{"job_id": job_id, "created_at": now, "payload": result}])
            return True

    def cancel_job(self, job_id: str) -> str | None:
        with self.engine.begin() as c:
            row = c.execute(select(jobs_t.c.status).where(jobs_t.c.id == job_id)).first()
            if row is None or row[0] not in CANCELABLE_STATUSES:
                return None
            r = c.execute(update(jobs_t).where(jobs_t.c.id == job_id, jobs_t.c.status == row[0])
                          .values(status="canceled", finished_at=utcnow()))
            return row[0] if r.rowcount == 1 else None

    def requeue_unfinished(self) -> list[str]:
        with self.engine.begin() as c:
            c.execute(update(jobs_t).where(jobs_t.c.status == "running").values(status="queued", started_at=None))
            return [r[0] for r in c.execute(select(jobs_t.c.id).where(jobs_t.c.status == "queued")
                                            .order_by(jobs_t.c.created_at, jobs_t.c.id))]

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            r = c.execute(select(results_t.c.payload).where(results_t.c.job_id == job_id)).first()
        return None if r is None else r[0]

    # ------------------------------------------------------------------ webhooks
    def set_webhook(self, target: str, url: str) -> None:
        with self.engine.begin() as c:
            c.execute(insert(webhooks_t), [{"target": target, "url": url, "state": "pending", "attempts": [],
                                            "created_at": utcnow()}])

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

    # ------------------------------------------------------------------ batches
    def get_batch(self, batch_id: str) -> dict[str, Any] | None:
        with self.engine.connect() as c:
            b = c.execute(select(batches_t).where(batches_t.c.id == batch_id)).first()
            if b is None:
                return None
            counts = dict(c.execute(select(jobs_t.c.status, func.count()).where(jobs_t.c.batch_id == batch_id)
                                    .group_by(jobs_t.c.status)).all())
        out = dict(b._mapping)
        out["created_at"] = _aware(out["created_at"])
        out["counts"] = {s: int(counts.get(s, 0)) for s in JOB_STATUSES}
        return out


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()
