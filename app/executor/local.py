"""The embedded executor: a pool of long-lived worker processes driven by one dispatcher thread.

* The event loop never runs CPU work: routes only call ``submit``/``cancel`` (non-blocking).
* When a worker process is idle, the dispatcher thread claims the next queued jobs in the
  store under a lease held by this executor (queued -> running; up to
  :data:`CLAIMS_PER_WORKER` per process in one transaction, so a claimed job may wait a few
  fits for a free process) and sends one to the idle process, which reads the job's series
  and config from the store over its own connection; a writer thread writes the answers
  (succeeded/failed) to the store as the lease holder, those that arrive close together in
  one transaction, so the dispatcher hands out the next job while results are being written.
* Every third of a lease it renews the leases it holds; a job missing from the renewal was
  canceled (possibly through another server on the same database): its worker is killed.
  It also re-queues any expired lease it sees and takes over queued jobs nobody dispatched
  (retries whose backoff has passed, jobs of a server that stopped). Several servers on one
  database therefore share the queue and never run one job twice at the same time.
* Cancel: a queued job is dropped; the worker running a job is killed and replaced. The
  store's conditional ``finish_job`` (the holder, while running) means a canceled job is
  never later marked succeeded.
* Timeout: the worker is killed and replaced, the job is ``failed``.
* A crashed worker (segfault, OOM kill, ``os._exit``) is replaced and its job retried with
  backoff, up to ``AQF_MAX_ATTEMPTS`` attempts; then it is ``failed``. The server stays up.
"""

from __future__ import annotations

import collections
import logging
import multiprocessing as mp
import os
import queue
import threading
import time
from multiprocessing.connection import wait
from typing import TYPE_CHECKING, Any

from ..problems import TYPE_BASE, field_error, problem_document
from ..store.base import Claim, JobStore, Outcome
from .base import Executor
from .worker import (DEFAULT_JOB_FUNCTION, LeasePolicy, timeout_problem, unstorable_problem, worker_identity,
                     worker_main, write_outcome, write_outcomes)

if TYPE_CHECKING:
    from ..domain.notify import Notifier

log = logging.getLogger("app.executor")

#: Jobs claimed in one transaction per worker process: the claim's round trips are shared by
#: them, and a job waits for a free process for at most a few fits (while its lease is held).
CLAIMS_PER_WORKER = 4
#: The writer stores the answers that arrive within this time of each other in one transaction
#: (at most WRITE_BATCH), while other jobs run; the progress of a batch lags by at most this much.
WRITE_LINGER_SECONDS = 0.1
WRITE_BATCH = 64


class _Worker:
    def __init__(self, ctx: Any, job_function: str, store_arguments: dict[str, Any]):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=worker_main, args=(child, job_function, store_arguments), daemon=True,
                                name="aqf-worker")
        self.proc.start()
        child.close()
        self.job_id: str | None = None
        self.started = 0.0

    def kill(self) -> None:
        try:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(5)
        except Exception:  # pragma: no cover
            pass
        try:
            self.conn.close()
        except Exception:  # pragma: no cover
            pass


class LocalExecutor(Executor):
    def __init__(self, store: JobStore, workers: int = 1, timeout: float = 600.0,
                 job_function: str = DEFAULT_JOB_FUNCTION, start_method: str = "forkserver",
                 policy: LeasePolicy = LeasePolicy(), notifier: "Notifier | None" = None):
        self.store = store
        self.notifier = notifier  # told of every job that finished (webhooks)
        self.policy = policy
        self.worker_id = worker_identity("local")
        self._next_housekeeping = 0.0
        self._housekept = False
        self.n_workers = max(1, int(workers))
        self.timeout = float(timeout)
        self.job_function = job_function
        self.ctx = mp.get_context(start_method)
        if start_method == "forkserver":
            self.ctx.set_forkserver_preload(["app.executor.worker", "app.domain.jobs", "app.executor.preload"])
        self._pending: collections.deque[str] = collections.deque()
        self._queued: set[str] = set()
        self._claimed: collections.deque[Claim] = collections.deque()  # claimed, not yet on a worker
        self.claim_batch = CLAIMS_PER_WORKER * self.n_workers
        self._cancels: set[str] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._workers: list[_Worker] = []
        self._thread: threading.Thread | None = None
        self._idle_deaths = 0
        self._unwritten: list[tuple[str, str, dict[str, Any], int]] = []  # finishes the store refused; retried
        self._unwritten_lock = threading.Lock()
        self._answers: queue.Queue[tuple[str, str, dict[str, Any]] | None] = queue.Queue()  # for the writer
        self._writer: threading.Thread | None = None
        self._writer_stopping = False

    # ------------------------------------------------------------------ interface
    def start(self) -> None:
        """Start the pool; queued jobs already in the store are taken up by the first housekeeping."""
        self._workers = [self._new_worker() for _ in range(self.n_workers)]
        self._thread = threading.Thread(target=self._run, name="aqf-dispatcher", daemon=True)
        self._writer = threading.Thread(target=self._write_answers, name="aqf-result-writer", daemon=True)
        self._writer.start()
        self._thread.start()
        log.info("local executor started with %d worker process(es)", self.n_workers)

    def submit(self, job_id: str) -> None:
        with self._lock:
            if job_id not in self._queued:
                self._queued.add(job_id)
                self._pending.append(job_id)
        self._wake()

    def cancel(self, job_id: str) -> None:
        with self._lock:
            self._cancels.add(job_id)
        self._wake()

    def shutdown(self) -> None:
        """Stop the pool; jobs it was running go back to queued (or expire if the store is down)."""
        if self.notifier is not None:
            self.notifier.close()
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(10)
        if self._writer is not None:  # the answers already received are written before the leases go back
            self._answers.put(None)
            self._writer.join(30)
        for w in self._workers:
            try:
                w.conn.send(None)
            except Exception:
                pass
        deadline = time.monotonic() + 2
        for w in self._workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            w.kill()
        self._workers = []
        try:  # the jobs this server ran go back to the queue at once, their attempt given back
            released = self.store.release_leases(self.worker_id)
            if released:
                log.info("released %d running job(s) to the queue", len(released))
        except Exception:  # the store is down: the leases expire on their own
            log.warning("could not release the leases of this server; they expire in %g s",
                        self.policy.lease_seconds)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        log.info("local executor stopped")

    def healthy(self) -> bool:
        return all(t is not None and t.is_alive() for t in (self._thread, self._writer))

    # ------------------------------------------------------------------ dispatcher
    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (OSError, ValueError):
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception:  # the dispatcher must survive anything (e.g. a locked database)
                log.exception("dispatcher step failed; retrying")
                time.sleep(0.5)

    def _step(self) -> None:
        if self._unwritten:
            self._retry_unwritten()
        if time.monotonic() >= self._next_housekeeping:
            self._housekeeping()
        self._handle_cancels()
        self._handle_timeouts()
        self._dispatch()
        objs: list[Any] = [self._wake_r]
        for w in self._workers:
            objs.append(w.proc.sentinel)
            if w.job_id is not None:
                objs.append(w.conn)
        wait(objs, timeout=0.5)
        try:
            while os.read(self._wake_r, 4096):
                pass
        except (BlockingIOError, OSError):
            pass
        for i, w in enumerate(list(self._workers)):
            if w.job_id is not None:
                try:
                    while w.job_id is not None and w.conn.poll():
                        self._on_message(w, w.conn.recv())
                except (EOFError, OSError):
                    pass
            if not w.proc.is_alive():
                self._on_death(i, w)

    def _finish(self, job_id: str, status: str, _attempt: int = 0, **kw: Any) -> bool:
        """Complete one job (:func:`write_outcome`: a result the store cannot hold fails the job)
        without losing it: a refused write is retried every step; after 40 refused attempts
        (about 20 s) a result's job is failed instead; a status still not writable is left to
        the lease: it expires and the job is retried.
        """
        try:
            finished = write_outcome(self.store, Outcome(job_id, status, **kw), worker_id=self.worker_id)
        except Exception as e:
            if _attempt >= 40:
                if status == "succeeded":
                    return self._finish(job_id, "failed", error=unstorable_problem(job_id, type(e).__name__))
                log.error("job %s: giving up writing status %s; retried when its lease expires", job_id, status)
                return False
            if _attempt == 0:
                log.warning("job %s: could not write status %s (%s); retrying", job_id, status, type(e).__name__)
            with self._unwritten_lock:
                self._unwritten.append((job_id, status, kw, _attempt + 1))
            return False
        if finished and self.notifier is not None:
            self.notifier.notify([job_id])
        return finished

    def _retry_unwritten(self) -> None:
        with self._unwritten_lock:
            pending, self._unwritten = self._unwritten, []
        for job_id, status, kw, attempt in pending:
            self._finish(job_id, status, attempt, **kw)

    def _on_message(self, w: _Worker, msg: tuple) -> None:
        status, job_id, outcome = msg
        if job_id != w.job_id:  # an answer for a job we gave up on
            return
        w.job_id = None  # free for the next job at once: the writer thread stores this answer
        self._answers.put((job_id, status, outcome))

    def _write_answers(self) -> None:
        """The writer thread: the answers that arrive close together are written in one transaction."""
        while (batch := self._next_answers()) is not None:
            outcomes = [Outcome(job_id, status, **outcome) for job_id, status, outcome in batch]
            try:
                done = write_outcomes(self.store, outcomes, worker_id=self.worker_id)
            except Exception:  # noqa: BLE001 - the store is unavailable: each is retried by the dispatcher
                done = [self._write_one(*answer) for answer in batch]
            else:
                if self.notifier is not None:
                    self.notifier.notify([o.job_id for o, finished in zip(outcomes, done) if finished])
            for o, finished in zip(outcomes, done):
                log.info("job %s %s", o.job_id, o.status if finished else f"{o.status} after cancel: outcome discarded")
            if self._writer_stopping:
                return

    def _next_answers(self) -> list[tuple[str, str, dict[str, Any]]] | None:
        """The next answers to write (None: stop). While other jobs are running, their answers
        are waited for up to :data:`WRITE_LINGER_SECONDS`, so that one transaction stores several."""
        first = self._answers.get()
        if first is None:
            return None
        batch = [first]
        deadline = time.monotonic() + WRITE_LINGER_SECONDS
        while len(batch) < WRITE_BATCH:
            wait_for = deadline - time.monotonic() if any(w.job_id is not None for w in self._workers) else 0.0
            try:
                answer = self._answers.get(timeout=wait_for) if wait_for > 0 else self._answers.get_nowait()
            except queue.Empty:
                break
            if answer is None:
                self._writer_stopping = True
                break
            batch.append(answer)
        return batch

    def _write_one(self, job_id: str, status: str, outcome: dict[str, Any]) -> bool:
        try:
            return self._finish(job_id, status, **outcome)
        except Exception:  # noqa: BLE001 - never lose the writer; the lease expires and the job is retried
            log.exception("job %s: writing its answer failed", job_id)
            return False

    def _on_death(self, i: int, w: _Worker) -> None:
        code = w.proc.exitcode
        job_id = w.job_id
        w.kill()
        if job_id is not None:
            self._idle_deaths = 0
            try:
                new = self.store.release_job(job_id, self.worker_id, f"worker process crashed (exit code {code})",
                                             **self.policy.retry_kwargs(job_id))
            except Exception:  # the store is down: the lease expires and whoever sees it retries the job
                new = "left to its lease"
            log.warning("job %s: worker crashed (exit code %s); job %s", job_id, code, new)
        else:
            self._idle_deaths += 1
            log.warning("idle worker died (exit code %s); restarting", code)
            time.sleep(min(5.0, 0.05 * 2 ** min(self._idle_deaths, 7)))
        if not self._stop.is_set():
            self._workers[i] = self._new_worker()

    def _new_worker(self) -> _Worker:
        return _Worker(self.ctx, self.job_function, self.store.reopen_arguments())

    def _replace(self, w: _Worker) -> None:
        w.kill()
        i = self._workers.index(w)
        self._workers[i] = self._new_worker()

    def _handle_cancels(self) -> None:
        with self._lock:
            cancels, self._cancels = self._cancels, set()
            if cancels:
                self._pending = collections.deque(j for j in self._pending if j not in cancels)
                self._queued -= cancels
        if cancels:
            self._claimed = collections.deque(c for c in self._claimed if c.job_id not in cancels)
        for job_id in cancels:
            for w in list(self._workers):
                if w.job_id == job_id:
                    w.job_id = None
                    self._replace(w)
                    log.info("job %s canceled while running: worker terminated", job_id)

    def _handle_timeouts(self) -> None:
        now = time.monotonic()
        for w in list(self._workers):
            if w.job_id is not None and now - w.started > self.timeout:
                job_id, w.job_id = w.job_id, None
                self._replace(w)
                self._finish(job_id, "failed", error=timeout_problem(job_id, self.timeout))
                log.warning("job %s failed: timeout", job_id)

    def _dispatch(self) -> None:
        for w in self._workers:
            if w.job_id is not None or not w.proc.is_alive():
                continue
            claim = self._next_claim()
            if claim is None:
                return
            self._start_on(w, claim)

    def _next_claim(self) -> Claim | None:
        """The next claimed job; when none is left, the next few queued ones are claimed in one transaction."""
        while not self._claimed:
            with self._lock:
                if not self._pending:
                    return None
                ids = [self._pending.popleft() for _ in range(min(self.claim_batch, len(self._pending)))]
                self._queued.difference_update(ids)
            try:
                claimed = self.store.claim(ids, self.worker_id, self.policy.lease_seconds)
            except Exception:
                with self._lock:  # e.g. the store is briefly unavailable: keep the jobs, retry later
                    back = [j for j in ids if j not in self._queued]
                    self._queued.update(back)
                    self._pending.extendleft(reversed(back))
                raise
            self._claimed.extend(claimed)  # the rest is not queued any more (canceled, erased, another server's)
        return self._claimed.popleft()

    def _housekeeping(self) -> None:
        """Renew our leases, stop jobs canceled elsewhere, re-queue expired leases, take up orphans."""
        self._next_housekeeping = time.monotonic() + self.policy.heartbeat_seconds
        held = self.store.renew_leases(self.worker_id, self.policy.lease_seconds)
        for w in list(self._workers):
            if w.job_id is not None and w.job_id not in held:
                log.info("job %s is no longer ours (canceled or taken over): worker terminated", w.job_id)
                w.job_id = None
                self._replace(w)
        self._claimed = collections.deque(c for c in self._claimed if c.job_id in held)
        requeued, failed = self.store.requeue_expired(**self.policy.retry_kwargs())
        if requeued or failed:
            log.warning("expired leases: %d job(s) re-queued, %d failed after %d attempts",
                        len(requeued), len(failed), self.policy.max_attempts)
        # Undispatched (retries whose backoff passed) and long-queued jobs (their server may be
        # gone): several servers may take the same job up; the conditional claim runs it once.
        # At start-up every queued job is taken up.
        stale = self.policy.lease_seconds if self._housekept else 0.0
        orphans = (self.store.dispatchable_jobs(stale_seconds=None, limit=100_000)
                   + self.store.dispatchable_jobs(stale_seconds=stale, limit=100_000))
        self._housekept = True
        for job_id in orphans:
            self.submit(job_id)
        self.store.set_dispatched(orphans)

    def _start_on(self, w: _Worker, claim: Claim) -> None:
        job_id = claim.job_id
        try:
            w.conn.send(tuple(claim))
        except (OSError, ValueError):
            self._finish(job_id, "failed", error=problem_document(
                500, "could not hand the job to a worker process", type_=TYPE_BASE + "worker-crashed",
                errors=[field_error("job", "worker unavailable")]))
            return
        w.job_id = job_id
        w.started = time.monotonic()
        log.info("job %s running", job_id)
