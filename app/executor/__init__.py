"""Job executors: where the CPU work runs (never on the event loop)."""

from .base import Executor

__all__ = ["Executor", "make_executor"]


def make_executor(settings, store) -> Executor:
    """The executor ``settings.executor`` names, over ``store``."""
    from .local import LocalExecutor
    from .worker import LeasePolicy

    from ..domain.notify import Notifier

    notifier = Notifier(store, settings) if settings.webhook_secret else None
    return LocalExecutor(store, workers=settings.workers, timeout=settings.job_timeout_seconds,
                         policy=LeasePolicy.from_settings(settings), notifier=notifier)
