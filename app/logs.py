"""Structured logs: one JSON object per line, with the request id, and nothing from the data.

Clinical data must not reach a log: no measurement values, subject ids or SQL parameters.
The rules that keep them out:

* messages of the service name records by their random ids only;
* SQLAlchemy is built with ``hide_parameters=True`` (:mod:`app.store.sql`);
* a traceback is logged with its frames and the exception *types* only: the message of an
  exception may quote its input (a driver error quotes the row it refused), so it is dropped.
"""

from __future__ import annotations

import json
import logging
import sys
import traceback
from contextvars import ContextVar
from datetime import datetime, timezone
from typing import Any

#: The id of the request being served (``X-Request-ID``), or None outside a request.
request_id: ContextVar[str | None] = ContextVar("request_id", default=None)


def redacted_traceback(exc: BaseException) -> str:
    """The traceback of ``exc`` (and its causes) with every exception message removed."""
    lines: list[str] = []
    seen: set[int] = set()
    chain: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        chain.append(e)
        e = e.__cause__ or (None if e.__suppress_context__ else e.__context__)
    for i, e in enumerate(reversed(chain)):
        if i:
            lines.append("\nThe above exception led to the following:\n")
        lines.append("Traceback (most recent call last):\n")
        lines.extend(traceback.format_tb(e.__traceback__))
        lines.append(f"{type(e).__module__}.{type(e).__qualname__} (message withheld)\n")
    return "".join(lines).rstrip("\n")


class JsonFormatter(logging.Formatter):
    """``{"time", "level", "logger", "message", "request_id", "exception"}`` on one line."""

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        rid = getattr(record, "request_id", None) or request_id.get()
        if rid:
            doc["request_id"] = rid
        if record.exc_info and record.exc_info[1] is not None:
            doc["exception"] = redacted_traceback(record.exc_info[1])
        return json.dumps(doc, ensure_ascii=False)


def log_config(level: str) -> dict[str, Any]:
    """A :func:`logging.config.dictConfig` document (also given to uvicorn) writing JSON lines to stderr."""
    handler = {"class": "logging.StreamHandler", "formatter": "json", "stream": "ext://sys.stderr"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": JsonFormatter}},
        "handlers": {"stderr": handler},
        "root": {"handlers": ["stderr"], "level": level.upper()},
        "loggers": {
            # uvicorn's own handlers would print a second, plain copy
            "uvicorn": {"handlers": [], "propagate": True},
            "uvicorn.error": {"handlers": [], "propagate": True},
            "uvicorn.access": {"handlers": [], "propagate": True},
            # SQLAlchemy logs statements with their parameters at INFO: never above WARNING here
            "sqlalchemy": {"level": "WARNING"},
        },
    }


def configure(level: str = "info") -> None:
    import logging.config

    logging.config.dictConfig(log_config(level))
    logging.captureWarnings(True)
    sys.excepthook = _log_uncaught


def _log_uncaught(exc_type, exc, tb) -> None:  # pragma: no cover - process-level last resort
    logging.getLogger("app").critical("uncaught exception", exc_info=(exc_type, exc, tb))
