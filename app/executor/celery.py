"""The scale-out executor: jobs travel as Celery messages to ``aqf worker`` processes.

The store, not the broker, is the source of truth. A message carries only job ids (a chunk
of a batch's jobs); the worker claims them under a lease in one transaction, runs the same
job function as the local executor (:mod:`app.executor.worker`) and completes them as the
lease holder, several outcomes per transaction (:data:`COMPLETIONS_PER_WRITE`), all of them
before the message is acknowledged.

Delivery is at least once, and the leases make a second delivery harmless:

* ``task_acks_late``: a message is acknowledged after its task ran, so a worker that dies
  with it unacknowledged has it delivered again (RabbitMQ at once; Redis after the
  visibility timeout). The new delivery finds the jobs running under a live lease, or
  already finished, and drops them: the conditional claim never runs a job twice at once.
* ``worker_prefetch_multiplier = 1``: a worker process reserves one message at a time, so a
  chunk waits in the broker, not behind a busy process.
* ``task_reject_on_worker_lost = False``: a message whose worker process died is not put
  back at once (a job that kills its process would loop); the jobs' leases expire instead,
  and the sweeper re-queues them with backoff, one job per message, until
  ``AQF_MAX_ATTEMPTS``.
* Redis ``visibility_timeout`` (``AQF_VISIBILITY_TIMEOUT_SECONDS``, 1 h): longer than any
  chunk runs, so a slow chunk is not delivered a second time while it runs; a lost worker's
  jobs come back through their leases after ``AQF_LEASE_SECONDS`` (30 s) long before that.
* Leases: a worker renews the leases of the jobs it holds every third of a lease; a job
  missing from a renewal was canceled: the worker abandons it (cooperative cancel, within
  one heartbeat). Every API replica runs a sweeper at the same period: it re-queues expired
  leases, publishes jobs whose publication failed or whose backoff has passed, and, when the
  broker queue is empty, jobs queued longer than a lease (their message was lost, e.g. by a
  broker restarted without persistence).
"""

from __future__ import annotations

import ctypes
import logging
import queue
import threading
import time
from collections import deque
from typing import Any, Callable

from ..store.base import JobStore, Outcome
from .base import Executor, ExecutorUnavailable
from .worker import (DEFAULT_JOB_FUNCTION, ConfigCache, LeasePolicy, import_string, retrying, run_claimed,
                     timeout_problem, warmup, worker_identity, write_outcomes)

log = logging.getLogger("app.executor")

TASK_NAME = "aqf.run_jobs"
QUEUE = "aqf"


def make_celery(settings: Any) -> Any:
    """The Celery application of the broker ``settings.broker_url`` (``redis://`` or ``amqp://``)."""
    from celery import Celery

    app = Celery("aqf", broker=settings.broker_url, set_as_current=False)
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=False,
        worker_prefetch_multiplier=1,
        task_default_queue=QUEUE,
        task_ignore_result=True,  # results live in the store
        task_serializer="json",
        accept_content=["json"],
        broker_transport_options={"visibility_timeout": float(settings.visibility_timeout_seconds),
                                  "socket_connect_timeout": 3, "socket_timeout": 10},
        broker_connection_timeout=3,
        broker_connection_retry_on_startup=True,
        broker_connection_max_retries=None,  # a worker waits out a broker restart
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
    )
    return app


# ----------------------------------------------------------------------------- API side
class CeleryExecutor(Executor):
    """Publishes chunks of job ids; a sweeper thread keeps the store and the broker in step."""

    #: How long shutdown waits for each thread (the publisher sending what is queued).
    shutdown_wait_seconds = 10.0

    def __init__(self, store: JobStore, settings: Any, policy: LeasePolicy | None = None):
        self.store = store
        self.celery = make_celery(settings)
        self.chunk_size = int(settings.chunk_size)
        self.policy = policy or LeasePolicy.from_settings(settings)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._outbox: queue.SimpleQueue[list[str] | None] = queue.SimpleQueue()  # chunks to publish
        self._publisher: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._sweep_loop, name="aqf-sweeper", daemon=True)
        self._publisher = threading.Thread(target=self._publish_loop, name="aqf-publisher", daemon=True)
        self._thread.start()
        self._publisher.start()
        log.info("celery executor started (chunks of %d jobs)", self.chunk_size)

    def shutdown(self) -> None:
        """Stop the sweeper and the publisher; the chunks the publisher has not taken up by then are
        marked undispatched, for the sweeper of any replica to publish (a chunk it is sending
        when the process ends is found by the rule for lost messages)."""
        self._stop.set()
        self._outbox.put(None)
        for thread in (self._thread, self._publisher):
            if thread is not None:
                thread.join(self.shutdown_wait_seconds)
        unsent = []
        while not self._outbox.empty():
            unsent += self._outbox.get_nowait() or []
        self._undispatch(unsent)
        self.celery.close()

    def healthy(self) -> bool:
        return all(t is not None and t.is_alive() for t in (self._thread, self._publisher))

    def ensure_available(self) -> None:
        """One round trip to the broker; :class:`ExecutorUnavailable` when it does not answer."""
        self.queue_depth()

    def queue_depth(self) -> int:
        """Messages waiting in the broker queue (raises :class:`ExecutorUnavailable`)."""
        try:
            with self.celery.connection_for_write() as conn:
                conn.ensure_connection(max_retries=1, interval_start=0, interval_step=0.2, timeout=3)
                queue = self.celery.amqp.queues[QUEUE]
                return int(queue(conn.default_channel).queue_declare().message_count)
        except Exception as e:  # noqa: BLE001 - any broker failure means "not now"
            raise ExecutorUnavailable(f"the message broker does not answer ({type(e).__name__})") from None

    def submit(self, job_id: str) -> None:
        self.submit_many([job_id])

    def submit_many(self, job_ids: list[str]) -> None:
        """Hand the jobs, in chunks, to the publisher thread; what cannot be published is left to the sweeper.

        The jobs are committed as queued before this is called (the store is the source of
        truth), so the answer to their submission need not wait for the broker: one message
        costs about 1 ms of this process's CPU and a round trip to the broker, 400 messages for
        a 10 000-job batch in chunks of 25. The publisher sends the chunks in order while the
        answer goes out. A chunk the broker refuses is marked undispatched for the sweeper, as
        is what is still waiting at shutdown; after a crash, the sweeper's rule for lost
        messages publishes the jobs again. Before :meth:`start` (no publisher) they are
        published at once.
        """
        chunks = [job_ids[i:i + self.chunk_size] for i in range(0, len(job_ids), self.chunk_size)]
        if self._publisher is None:
            self._send(chunks)
            return
        for chunk in chunks:
            self._outbox.put(chunk)

    def cancel(self, job_id: str) -> None:
        """Nothing to send: a queued job is skipped by the claim, a running one by its heartbeat."""

    def _publish_loop(self) -> None:
        """Publish the chunks of the outbox in order, those waiting together on one producer, until shutdown."""
        item = self._outbox.get()
        while item is not None:
            chunks = [item]
            while not self._outbox.empty() and (item := self._outbox.get_nowait()) is not None:
                chunks.append(item)
            self._send(chunks)
            if item is not None:
                item = self._outbox.get()

    def _publish(self, job_ids: list[str], chunk: int) -> None:
        self._send([job_ids[i:i + chunk] for i in range(0, len(job_ids), chunk)])

    def _send(self, chunks: list[list[str]]) -> None:
        """Publish one message per chunk; the jobs of the chunks not published are marked undispatched."""
        sent = 0
        try:
            with self.celery.producer_or_acquire() as producer:
                for chunk in chunks:
                    self.celery.send_task(TASK_NAME, args=[chunk], queue=QUEUE, producer=producer, retry=False)
                    sent += 1
        except Exception as e:  # noqa: BLE001
            rest = [job_id for chunk in chunks[sent:] for job_id in chunk]
            log.warning("could not publish %d job(s) (%s); the sweeper publishes them when the broker is back",
                        len(rest), type(e).__name__)
            self._undispatch(rest)

    def _undispatch(self, job_ids: list[str]) -> None:
        try:
            self.store.set_dispatched(job_ids, False)
        except Exception:  # noqa: BLE001 - the stale-job rule of the sweeper still finds them
            pass

    def _sweep_loop(self) -> None:
        while not self._stop.wait(self.policy.heartbeat_seconds):
            try:
                self.sweep()
            except Exception as e:  # noqa: BLE001 - the sweeper must survive a store or broker outage
                log.warning("sweep failed (%s); retrying", type(e).__name__)

    def sweep(self) -> None:
        """Re-queue expired leases; publish undispatched jobs one per message, then lost ones."""
        requeued, failed = self.store.requeue_expired(**self.policy.retry_kwargs())
        if requeued or failed:
            log.warning("expired leases: %d job(s) re-queued, %d failed", len(requeued), len(failed))
        # Retries go one job per message: a job that kills its worker fails alone.
        due = self.store.dispatchable_jobs(stale_seconds=None)
        if due:
            self.store.set_dispatched(due)
            self._publish(due, 1)
        if self.queue_depth() == 0:
            lost = self.store.dispatchable_jobs(stale_seconds=self.policy.lease_seconds)
            if lost:
                log.warning("%d queued job(s) have no message in the broker; publishing them again", len(lost))
                self.store.set_dispatched(lost)
                self._publish(lost, self.chunk_size)


# ----------------------------------------------------------------------------- worker side
class JobAbandoned(BaseException):
    """Raised inside the running job when its lease was lost (canceled, or taken over)."""


class JobTimedOut(BaseException):
    """Raised inside the running job when it ran longer than ``AQF_JOB_TIMEOUT_SECONDS``."""


def _raise_in(thread_id: int, exc: type[BaseException]) -> None:
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_id), ctypes.py_object(exc))


class _Heartbeat:
    """Renews the task's leases; stops the job it runs when that job is no longer held, or is too long."""

    def __init__(self, store: JobStore, worker_id: str, policy: LeasePolicy, timeout: float):
        self.store, self.worker_id, self.policy, self.timeout = store, worker_id, policy, timeout
        self.started = 0.0
        self.lock = threading.Lock()
        self.current: str | None = None
        self.abandoned: str | None = None
        self.timed_out: str | None = None
        self.held: set[str] | None = None  # the answer of the last renewal
        self.main = threading.get_ident()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="aqf-heartbeat", daemon=True)

    def __enter__(self) -> "_Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(5)

    def running(self, job_id: str | None) -> None:
        with self.lock:
            self.current = job_id
            self.started = time.monotonic()

    def lost(self, job_id: str) -> bool:
        """Whether the last renewal found ``job_id`` no longer held (canceled, or taken over)."""
        with self.lock:
            return self.held is not None and job_id not in self.held

    def _loop(self) -> None:
        tick = min(self.policy.heartbeat_seconds, max(0.5, self.timeout / 10))
        next_renewal = 0.0
        while not self._stop.wait(tick):
            with self.lock:
                if self.current is not None and time.monotonic() - self.started > self.timeout:
                    self.timed_out, self.current = self.current, None
                    _raise_in(self.main, JobTimedOut)
            if time.monotonic() < next_renewal:
                continue
            next_renewal = time.monotonic() + self.policy.heartbeat_seconds
            try:
                held = self.store.renew_leases(self.worker_id, self.policy.lease_seconds)
            except Exception:  # noqa: BLE001 - the next renewal may succeed; the lease has slack
                continue
            with self.lock:
                self.held = held
                if self.current is not None and self.current not in held:
                    self.abandoned, self.current = self.current, None
                    _raise_in(self.main, JobAbandoned)


class _WorkerRuntime:
    """What a worker process keeps between tasks: its store, job function and policy."""

    def __init__(self, settings: Any, job_function: str):
        from ..store import make_store

        self.store = make_store(settings.database_url)
        self.fn: Callable[..., Any] = import_string(job_function)
        self.policy = LeasePolicy.from_settings(settings)
        self.timeout = float(settings.job_timeout_seconds)
        self.identity = worker_identity("celery")
        self.configs = ConfigCache()
        from ..domain.notify import Notifier

        self.notifier = Notifier(self.store, settings) if settings.webhook_secret else None  # webhooks


_runtime: _WorkerRuntime | None = None


def run_jobs(task_id: str, job_ids: list[str]) -> None:
    """The task: claim the chunk, run each job still held, complete them as the lease holder.

    The task returns (and its message is acknowledged) only after every outcome is written.
    """
    rt = _runtime
    assert rt is not None, "the worker runtime is set up by worker_process_init"
    worker_id = f"{rt.identity}:{task_id[:12]}"
    claims = retrying(lambda: rt.store.claim(job_ids, worker_id, rt.policy.lease_seconds))
    if not claims:
        return
    pending = deque(claims)
    completions = _Completions(rt, worker_id)
    with _Heartbeat(rt.store, worker_id, rt.policy, rt.timeout) as hb:
        while pending or completions.outcomes:
            try:
                if not pending:
                    completions.write()
                    continue
                claim = pending[0]
                if hb.lost(claim.job_id):  # canceled or taken over since the chunk was claimed
                    pending.popleft()
                    log.info("job %s abandoned: canceled or taken over", claim.job_id)
                    continue
                started = time.monotonic()
                status, outcome = run_claimed(rt.fn, rt.store, rt.configs, claim, hb.running)
                pending.popleft()
                completions.add(Outcome(claim.job_id, status, **outcome), started)
            except JobTimedOut:  # delivered late, it may name the job before this one (already completed)
                hb.running(None)
                late, hb.timed_out = hb.timed_out, None
                if pending and late == pending[0].job_id:
                    pending.popleft()
                if late is not None:
                    completions.add(Outcome(late, "failed", error=timeout_problem(late, rt.timeout)), 0.0)
            except JobAbandoned:
                hb.running(None)
                if pending and (hb.abandoned == pending[0].job_id
                                or not _still_ours(rt.store, pending[0].job_id, worker_id)):
                    log.info("job %s abandoned: canceled or taken over", pending.popleft().job_id)
                hb.abandoned = None
    left = rt.store.release_leases(worker_id)  # nothing normally; a job we could not complete goes back
    if left:
        log.warning("released %d job(s) not completed by task %s", len(left), task_id)


#: A worker writes the outcomes of its chunk in one transaction per this many jobs, or sooner
#: when the oldest unwritten one started this long ago: a job's completion shows a fraction
#: of a second late, and a lost worker loses at most that much finished work to a retry.
COMPLETIONS_PER_WRITE = 16
COMPLETION_LINGER_SECONDS = 0.25


class _Completions:
    """The outcomes of a task's jobs not yet written, and their writing (as the lease holder)."""

    def __init__(self, rt: _WorkerRuntime, worker_id: str):
        self.rt, self.worker_id = rt, worker_id
        self.outcomes: list[Outcome] = []
        self.oldest = 0.0

    def add(self, outcome: Outcome, started: float) -> None:
        """Keep ``outcome`` (of a job whose function started at monotonic time ``started``); write when due."""
        self.oldest = started if not self.outcomes else min(self.oldest, started)
        self.outcomes.append(outcome)
        if len(self.outcomes) >= COMPLETIONS_PER_WRITE or time.monotonic() - self.oldest >= COMPLETION_LINGER_SECONDS:
            self.write()

    def write(self) -> None:
        """Write every kept outcome: in one transaction, or one by one if the store refuses the lot."""
        batch = list(self.outcomes)
        done = write_outcomes(self.rt.store, batch, worker_id=self.worker_id,
                              attempt=lambda call: retrying(call, data_errors=True))
        del self.outcomes[:len(batch)]  # kept until written: an interrupted write is written again
        if self.rt.notifier is not None:
            self.rt.notifier.notify([o.job_id for o, finished in zip(batch, done) if finished])
        for o, finished in zip(batch, done):
            log.info("job %s %s", o.job_id, o.status if finished else "finished after cancel: outcome discarded")


def _still_ours(store: JobStore, job_id: str, worker_id: str) -> bool:
    job = store.get_job(job_id)
    return job is not None and job["status"] == "running" and job["worker_id"] == worker_id


def configure_worker(app: Any, settings: Any, job_function: str = DEFAULT_JOB_FUNCTION) -> None:
    """Register the task and the process hooks: warm kernels once, one store per process."""
    from celery.signals import worker_init, worker_process_init

    @app.task(name=TASK_NAME, bind=True)
    def _task(self: Any, job_ids: list[str]) -> None:
        run_jobs(self.request.id or "", list(job_ids))

    def _warm(**_: Any) -> None:  # in the parent, before the pool forks: every child inherits it
        from ..store import make_store

        store = make_store(settings.database_url)
        store.initialize()  # a worker may start before any API replica
        store.dispose()
        warmup()
        from . import preload  # noqa: F401 - one tiny job through every first-call path

    def _process(**_: Any) -> None:
        global _runtime
        warmup()  # BLAS pinned in the child too (cheap: the kernels are loaded)
        _runtime = _WorkerRuntime(settings, job_function)

    worker_init.connect(_warm, weak=False)
    worker_process_init.connect(_process, weak=False)
