"""Job specs: ids or inline payloads -> validated (series, config) pairs -> queued jobs.

The routes and ``aqf fit`` call these functions; they raise :class:`app.problems.ProblemError`
naming the request's field (``jobs[3].series.values[7]``) and know the store and the
executor only by their interfaces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from pydantic import TypeAdapter, ValidationError

from ..executor.base import Executor
from ..problems import ProblemError, field_error, invalid, not_found, pydantic_errors, unsupported_media_type
from ..schemas import BatchCreate, JobCreate
from ..store.base import NewJob
from ..store.tenant import TenantStore
from .configs import check_observed, check_pair, normalize_config, samples_needed
from .ingest import (JSON_FORMAT, Rejected, Upload, accepted_media_types, decode_json, format_of, normalize_json,
                     require_usable)


@dataclass
class JobSpec:
    """A validated job: the normalized series and config, with their ids once stored.

    ``series_id`` / ``config_id`` are None for a payload given inline (stored by :func:`submit_jobs`).
    """

    series: dict[str, Any]
    config: dict[str, Any]
    series_id: str | None = None
    config_id: str | None = None
    callback_url: str | None = None


@dataclass(frozen=True)
class Quotas:
    """What one tenant may ask for (``AQF_QUOTA_*``)."""

    queued_jobs: int = 1000
    samples_per_series: int = 200_000
    subjects_per_batch: int = 500
    max_slots: int = 200_000
    """Grid slots of one series (missing samples count: each costs filter time)."""
    max_slots_per_sample: float = 20.0
    ratio_free_slots: int = 10_000
    """A grid up to this size is cheap whatever its gaps: the slots-per-sample limit applies to larger ones."""
    retry_after_seconds: int = 30
    """What a 429 for too many queued jobs suggests: about the time a few jobs take."""

    def check_series(self, payloads: list[dict[str, Any]], fields: list[str]) -> None:
        """422 naming the series with more observed samples than the quota (a retry cannot help: not 429)."""
        for payload, field in zip(payloads, fields):
            self.check_grid(int(payload["n_samples"]), int(payload["n_observed"]), field)
            if int(payload["n_observed"]) > self.samples_per_series:
                raise invalid([field_error(field, f"{payload['n_observed']} observed samples: more than the quota "
                                                  f"of {self.samples_per_series} (AQF_QUOTA_SAMPLES_PER_SERIES)")])

    def check_grid(self, slots: int, observed: int, field: str) -> None:
        """422 when a grid of ``slots`` with ``observed`` samples would cost far more than its data.

        A few samples far apart on a fine grid (months on a 1 min grid) would expand to
        millions of slots and minutes of CPU: refused, not run.
        """
        if slots > self.max_slots:
            raise invalid([field_error(field, f"{slots} grid slots: more than the limit of {self.max_slots} "
                                              "(AQF_MAX_SLOTS_PER_SERIES)")])
        if slots > max(self.ratio_free_slots, self.max_slots_per_sample * observed):
            raise invalid([field_error(field, f"{slots} grid slots for {observed} observed sample(s): more than "
                                              f"{self.max_slots_per_sample:g} slots per sample "
                                              "(AQF_MAX_SLOTS_PER_SAMPLE); check interval_minutes")])

    def check_submission(self, specs: list["JobSpec"], store: TenantStore, *, field: str) -> None:
        """422 for a batch over the subject quota; 429 with Retry-After when the queue of the tenant is full."""
        if len(specs) > self.subjects_per_batch:
            raise invalid([field_error(field, f"{len(specs)} jobs: more than the quota of {self.subjects_per_batch} "
                                              "per batch (AQF_QUOTA_SUBJECTS_PER_BATCH)")])
        queued = store.count_jobs(status="queued")
        if queued + len(specs) > self.queued_jobs:
            raise ProblemError(429, f"{queued} jobs queued; {len(specs)} more would pass the quota of "
                                    f"{self.queued_jobs} (AQF_QUOTA_QUEUED_JOBS)",
                               errors=[field_error(field, "too many queued jobs; retry when some have finished")],
                               headers={"Retry-After": str(self.retry_after_seconds)})


def get_or_404(getter: Callable[[str], dict[str, Any] | None], record_id: str, kind: str,
               field: str | None = None) -> dict[str, Any]:
    """The stored record, or a 404 problem (naming ``field`` of the request when given)."""
    rec = getter(record_id)
    if rec is None:
        e = not_found(kind, record_id)
        if field is not None:
            e.errors = [field_error(field, f"unknown {kind} id")]
        raise e
    return rec


def resolve_job_spec(spec: JobCreate, *, store: TenantStore, tolerance: float, prefix: str = "") -> JobSpec:
    """One job spec (ids or inline payloads) -> a validated pair; 404 for an unknown id."""
    p = prefix + "." if prefix else ""
    if (spec.series_id is None) == (spec.series is None):
        raise invalid([field_error(f"{p}series_id", "give exactly one of 'series_id' or 'series'")])
    if (spec.config_id is None) == (spec.config is None):
        raise invalid([field_error(f"{p}config_id", "give exactly one of 'config_id' or 'config'")])
    if spec.series_id is not None:
        series = get_or_404(store.get_series, spec.series_id, "series", f"{p}series_id")
    else:
        series = normalize_json(spec.series, tolerance=tolerance, prefix=f"{p}series")  # type: ignore[arg-type]
    if spec.config_id is not None:
        config = get_or_404(store.get_config, spec.config_id, "model config", f"{p}config_id")["config"]
    else:
        config = normalize_config(spec.config, prefix=f"{p}config")  # type: ignore[arg-type]
    check_pair(series, config, series_field=f"{p}series", config_field=f"{p}config")
    return JobSpec(series, config, spec.series_id, spec.config_id, spec.callback_url)


_job_list = TypeAdapter(list[JobCreate])


def resolve_job_specs(data: Any, *, store: TenantStore, tolerance: float) -> list[JobSpec]:
    """A decoded JSON batch (a list of job specs, or ``{"jobs": [...]}``) -> validated pairs."""
    try:
        specs = _job_list.validate_python(data) if isinstance(data, list) else BatchCreate.model_validate(data).jobs
    except ValidationError as e:
        raise invalid(pydantic_errors(e.errors(), "jobs" if isinstance(data, list) else "")) from None
    if not specs:
        raise invalid([field_error("jobs", "an empty batch: give at least one job")])
    return [resolve_job_spec(s, store=store, tolerance=tolerance, prefix=f"jobs[{i}]") for i, s in enumerate(specs)]


@dataclass
class BatchPlan:
    """The jobs of a batch, and the subjects of an upload that cannot become one (with why)."""

    specs: list[JobSpec]
    rejected: list[Rejected] = field(default_factory=list)


def pair_with_config(series_list: list[dict[str, Any]], config: dict[str, Any], *,
                     config_id: str | None = None) -> BatchPlan:
    """Every series of a multi-subject upload with one config; a subject the config cannot
    fit (too few samples for the window, ...) is rejected with its problem, the others kept.
    The config is checked once per sampling interval among the series, not once per subject."""
    plan = BatchPlan([])
    needs: dict[float, int | ProblemError] = {}
    for series in series_list:
        interval = float(series["interval_minutes"])
        if interval not in needs:
            try:
                needs[interval] = samples_needed(config, interval=interval)
            except ProblemError as e:
                needs[interval] = e
        problem = needs[interval] if isinstance(needs[interval], ProblemError) else None
        if problem is None:
            try:
                check_observed(series, config, needs[interval], series_field="series")  # type: ignore[arg-type]
            except ProblemError as e:
                problem = e
        if problem is None:
            plan.specs.append(JobSpec(series, config, None, config_id))
        else:
            plan.rejected.append(Rejected(series.get("subject_id"), problem))
    return plan


def resolve_batch(upload: Upload, *, config_id: str | None, store: TenantStore, tolerance: float) -> BatchPlan:
    """A batch body -> validated pairs: JSON job specs (all or nothing), or the subjects of an
    upload with ``config_id`` (every usable subject, the others rejected one by one; a 422 when
    none is usable).

    A JSON body is a list of job specs; every other format is a multi-subject upload (the API
    hands a multipart body over as its file part).
    """
    fmt = format_of(upload.media_type)
    if fmt is None:
        raise unsupported_media_type(upload.media_type, accepted_media_types("multipart/form-data"))
    if fmt is JSON_FORMAT:
        return BatchPlan(resolve_job_specs(decode_json(upload.content), store=store, tolerance=tolerance))
    if not config_id:
        raise invalid([field_error("config_id", "an upload batch needs config_id (query parameter or form field)")])
    config = get_or_404(store.get_config, config_id, "model config", "config_id")["config"]
    read = fmt.read(upload, tolerance)
    plan = pair_with_config(read.payloads, config, config_id=config_id)
    plan.rejected[:0] = read.rejected
    require_usable(len(plan.specs), plan.rejected)
    return plan


def submit_jobs(specs: list[JobSpec], *, store: TenantStore, executor: Executor, batch: bool,
                quotas: Quotas, batch_callback_url: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
    """Store the new series and configs, queue one job per spec (a batch record with ``batch``), submit them.

    The quotas are checked first, then the executor is asked whether it can take jobs now (its
    broker may be down): when either refuses (429, 503 :class:`ExecutorUnavailable`), nothing
    is stored. The new series and configs, the jobs, the batch and the callbacks are stored in
    one transaction (a failure leaves none of them), the callbacks with their jobs, so none can
    finish unannounced. The jobs are submitted together, so an executor can send a batch in chunks.
    """
    field = "jobs" if batch else "series"
    quotas.check_series([s.series for s in specs],
                        [f"jobs[{i}].series" if batch else "series" for i in range(len(specs))])
    quotas.check_submission(specs, store, field=field)
    executor.ensure_available()
    new_series: list[dict[str, Any]] = []
    new_configs: list[dict[str, Any]] = []
    new_jobs = [NewJob(_stored_or_new(s.series_id, s.series, new_series),
                       _stored_or_new(s.config_id, s.config, new_configs), s.callback_url) for s in specs]
    batch_id, jobs = store.create_submission(new_series, new_configs, new_jobs, batch=batch,
                                             batch_callback_url=batch_callback_url)
    for spec, job in zip(specs, jobs):
        spec.series_id, spec.config_id = job["series_id"], job["config_id"]
    executor.submit_many([job["id"] for job in jobs])
    return batch_id, jobs


def _stored_or_new(record_id: str | None, payload: dict[str, Any], new: list[dict[str, Any]]) -> str | int:
    """The id of a stored record, or the index of ``payload`` appended to the ``new`` records."""
    if record_id is not None:
        return record_id
    new.append(payload)
    return len(new) - 1
