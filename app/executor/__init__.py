"""Job executors: where the CPU work runs (never on the event loop)."""

from .base import Executor

__all__ = ["Executor", "make_executor"]


def make_executor(settings, store) -> Executor:
    """The executor ``settings.executor`` names, over ``store``."""
    from .worker import LeasePolicy

    if settings.executor == "celery":
        from .celery import CeleryExecutor

        return CeleryExecutor(store, settings)
    from ..domain.notify import Notifier
    from .local import LocalExecutor

    notifier = Notifier(store, settings) if settings.webhook_secret else None
    return LocalExecutor(store, workers=settings.workers, timeout=settings.job_timeout_seconds,
                         policy=LeasePolicy.from_settings(settings), notifier=notifier)
