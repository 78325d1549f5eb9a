"""Stand-in job functions for the executor tests (imported by the worker processes by name)."""

from __future__ import annotations

import os
import time


def dispatch(series, config):
    kind = config.get("behavior", "quick")
    if kind == "sleep":
        time.sleep(float(config.get("seconds", 30)))
        return {"slept": True}
    if kind == "crash":
        os._exit(3)
    if kind == "raise":
        from aqf.errors import SeriesTooShortError

        raise SeriesTooShortError("only 3 usable samples", field="z")
    if kind == "unstorable":
        return {"not json": {1, 2}}
    if kind == "bug":
        raise ZeroDivisionError("division by zero")
    return {"n": len(series["values"]), "pid": os.getpid()}


def poison_or_run(series, config):
    """The real job function (``run_job_stored``), except two kinds of subject the scale-out tests plant.

    A worker runs it only when started with the hidden ``--job-function`` option: nothing a
    client sends can make a production worker crash or stall.
    """
    subject = series.get("subject_id") or ""
    if subject.startswith("POISON"):
        os._exit(9)  # the worker process dies on every attempt
    if subject.startswith("SLOW"):
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # Python-level sleeps: a cancel can interrupt it
            time.sleep(0.05)
    from app.domain.jobs import run_job_stored

    return run_job_stored(series, config)
