"""The worker process: receives plain-data jobs over a pipe, runs the job function, answers."""

from __future__ import annotations

import importlib
import signal
from typing import Any, Callable


def import_string(path: str) -> Callable[..., Any]:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def warmup() -> None:
    """Compile (or load) the library's kernels before the first job."""
    try:
        import aqf

        aqf.warmup()
    except Exception:  # a failing warm-up must not kill the worker; the job reports the real error
        pass


def worker_main(conn: Any, job_function: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    from app.domain.results import failure_document

    fn = import_string(job_function)
    warmup()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if msg is None:
            return
        job_id, series, config = msg
        try:
            out = ("ok", job_id, fn(series, config))
        except Exception as e:  # noqa: BLE001 - every failure becomes a problem document
            out = ("error", job_id, failure_document(e))
        try:
            conn.send(out)
        except (BrokenPipeError, OSError):
            return
