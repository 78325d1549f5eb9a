"""The Celery executor's publisher: a batch's chunks are published in order after the
submission returns; a chunk the broker refuses, or one still waiting at shutdown, is marked
undispatched for the sweeper. The broker is a stand-in recording what is sent."""

from __future__ import annotations

import contextlib
import threading
import time

import pytest

from app.executor.celery import TASK_NAME, CeleryExecutor
from app.settings import Settings


class Store:
    """What the executor's sweeper and publisher ask of the store, recorded."""

    def __init__(self) -> None:
        self.undispatched: list[str] = []

    def requeue_expired(self, **kw):
        return [], []

    def dispatchable_jobs(self, **kw):
        return []

    def set_dispatched(self, job_ids, dispatched=True):
        if not dispatched:
            self.undispatched += job_ids


class Broker:
    """``send_task`` and ``producer_or_acquire`` of a Celery app: records each message's job
    ids; waits while ``gate`` is clear; refuses the message after ``fail_after`` were sent."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.sent: list[list[str]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.fail_after = fail_after

    def send_task(self, name, args, **kw):
        assert name == TASK_NAME
        self.gate.wait(10)
        if self.fail_after is not None and len(self.sent) >= self.fail_after:
            raise ConnectionError("the broker went away")
        self.sent.append(list(args[0]))

    @contextlib.contextmanager
    def producer_or_acquire(self):
        yield object()


def _executor(broker: Broker, store: Store) -> CeleryExecutor:
    ex = CeleryExecutor(store, Settings(executor="celery", broker_url="redis://127.0.0.1:1/0", chunk_size=3))
    ex.celery.send_task, ex.celery.producer_or_acquire = broker.send_task, broker.producer_or_acquire
    return ex


def _wait(condition, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


IDS = [f"{i:032x}" for i in range(8)]
CHUNKS = [IDS[0:3], IDS[3:6], IDS[6:8]]


def test_before_start_the_jobs_are_published_at_once():
    broker = Broker()
    _executor(broker, Store()).submit_many(IDS)
    assert broker.sent == CHUNKS


def test_the_submission_returns_before_the_broker_answers_and_the_chunks_go_out_in_order():
    broker, store = Broker(), Store()
    ex = _executor(broker, store)
    ex.start()
    try:
        broker.gate.clear()  # the broker does not answer yet
        ex.submit_many(IDS)
        ex.submit_many(["f" * 32])
        assert broker.sent == []
        broker.gate.set()
        _wait(lambda: len(broker.sent) == 4)
        assert broker.sent == CHUNKS + [["f" * 32]] and store.undispatched == []
    finally:
        ex.shutdown()


def test_a_chunk_the_broker_refuses_is_left_to_the_sweeper():
    broker, store = Broker(fail_after=1), Store()
    ex = _executor(broker, store)
    ex.start()
    try:
        ex.submit_many(IDS)
        _wait(lambda: len(store.undispatched) == 5)
        assert broker.sent == CHUNKS[:1] and store.undispatched == IDS[3:]
    finally:
        ex.shutdown()


def test_shutdown_lets_the_publisher_send_what_is_queued():
    broker, store = Broker(), Store()
    ex = _executor(broker, store)
    ex.start()
    broker.gate.clear()
    ex.submit_many(IDS)
    ex.submit_many(["f" * 32])
    threading.Timer(0.2, broker.gate.set).start()
    ex.shutdown()
    assert broker.sent == CHUNKS + [["f" * 32]] and store.undispatched == []
    assert not ex.healthy()


def test_chunks_still_waiting_when_shutdown_gives_up_are_marked_undispatched():
    broker, store = Broker(), Store()
    ex = _executor(broker, store)
    ex.shutdown_wait_seconds = 0.2
    ex.start()
    broker.gate.clear()  # the broker does not answer within the shutdown's wait
    ex.submit_many(IDS)
    _wait(lambda: ex._outbox.empty())  # the publisher has taken up the three chunks and waits on the broker
    ex.submit_many(["f" * 32])
    ex.shutdown()
    assert store.undispatched == ["f" * 32]
    broker.gate.set()
    _wait(lambda: len(broker.sent) == 3)
    assert broker.sent == CHUNKS


@pytest.mark.parametrize("started", [False, True])
def test_healthy_needs_the_sweeper_and_the_publisher(started):
    ex = _executor(Broker(), Store())
    if started:
        ex.start()
    try:
        assert ex.healthy() is started
    finally:
        if started:
            ex.shutdown()
