"""Request and response schemas: one per direction (``*Create`` in, ``*Public`` out)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

import re

from pydantic import AwareDatetime, BaseModel, BeforeValidator, ConfigDict, Field

from aqf.fitwarnings import CODES as WARNING_CODES

from .store.base import JobStatus

#: Longest subject id a series keeps (an upload's longer ids are refused per subject).
SUBJECT_ID_MAX_LENGTH = 200

# A measurement: a JSON number (never a string), finite; null marks a missing sample.
Measurement = Annotated[float | None, Field(strict=True, allow_inf_nan=False)]
# strict: a JSON true is not the number 1
FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
#: The shortest and longest sampling interval, tau or period (minutes): 60 ms, and about 19 years.
MIN_MINUTES, MAX_MINUTES = 1e-3, 1e7
Minutes = Annotated[float, Field(strict=True, ge=MIN_MINUTES, le=MAX_MINUTES, allow_inf_nan=False)]

#: Text a person typed (names, subject ids): no control characters (PostgreSQL refuses NUL in text).
TEXT_PATTERN = r"^[^\x00-\x1f\x7f]*$"
Text200 = Annotated[str, Field(max_length=200, pattern=TEXT_PATTERN)]
#: The id of a stored record as a request may spell it.
ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
RecordId = Annotated[str, Field(min_length=1, max_length=64, pattern=ID_PATTERN)]

#: RFC 3339 section 5.6 date-time: extended format, a ``T`` separator, seconds and an offset are required.
RFC3339 = re.compile(r"\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d+)?([Zz]|[+-]\d{2}:\d{2})")
RFC3339_REASON = "not an RFC 3339 date-time (YYYY-MM-DDThh:mm:ss[.fraction] and Z or +hh:mm)"


def has_control_characters(text: str) -> bool:
    return re.search(r"[\x00-\x1f\x7f]", text) is not None


def _rfc3339_text(value: Any) -> Any:
    """Refuse what ISO 8601 allows but RFC 3339 does not (week and ordinal dates, basic format, a space),
    and numbers (pydantic would read them as Unix times)."""
    if isinstance(value, datetime):
        return value
    if not isinstance(value, str) or not RFC3339.fullmatch(value.strip()):
        raise ValueError(RFC3339_REASON)
    return value


Rfc3339Time = Annotated[AwareDatetime, BeforeValidator(_rfc3339_text)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)


# ----------------------------------------------------------------------------- problems
class FieldErrorPublic(BaseModel):
    field: str
    reason: str


class ProblemPublic(BaseModel):
    """RFC 9457 problem details."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[FieldErrorPublic] = []


# ----------------------------------------------------------------------------- series
class Sample(_In):
    time: Rfc3339Time = Field(description="RFC 3339 time with offset")
    value: Measurement = Field(description="temperature in `unit`; null = missing")


def _measurements(lo: float, hi: float) -> dict[str, Any]:
    return {"anyOf": [{"type": "number", "minimum": lo, "maximum": hi}, {"type": "null"}]}


#: The physiological range 25-45 Cel in each unit (the rule of app.domain.ingest, stated for clients).
_RANGE = {"Cel": (25.0, 45.0), "[degF]": (77.0, 113.0)}
_SERIES_RULES: dict[str, Any] = {
    # exactly one form: values on a grid (with start and interval), or timestamped samples
    # (a field given as null counts as absent)
    "oneOf": [{"required": ["values", "start", "interval_minutes"],
               "properties": {"values": {"type": "array"}, "start": {"type": "string"},
                              "interval_minutes": {"type": "number"}, "samples": {"type": "null"}}},
              {"required": ["samples"], "properties": {"samples": {"type": "array"}, "values": {"type": "null"}}}],
    "allOf": [{"if": {"properties": {"unit": {"const": unit}}},
               "then": {"properties": {"values": {"items": _measurements(lo, hi)},
                                       "samples": {"items": {"properties": {"value": _measurements(lo, hi)}}}}}}
              for unit, (lo, hi) in _RANGE.items()],
}


class SeriesCreate(_In):
    """One series: regular `values` from `start` every `interval_minutes`, or timestamped `samples`.

    At least one value must be a number (not null); the whole series spans at most
    `AQF_MAX_SLOTS_PER_SERIES` grid slots and must lie in the years 1-9999.
    """

    subject_id: Text200 | None = None
    unit: str = Field(max_length=40, pattern=TEXT_PATTERN,
                      description="UCUM unit of the values: Cel or [degF] (or a synonym: C, °C, degC, celsius, F, °F, "
                                  "degF)")
    start: Rfc3339Time | None = Field(default=None, description="RFC 3339 time of values[0]")
    interval_minutes: Minutes | None = None
    values: list[Measurement] | None = Field(default=None, min_length=1,
                                             json_schema_extra={"contains": {"type": "number"}})
    samples: list[Sample] | None = Field(default=None, min_length=1,
                                         json_schema_extra={"contains": {"properties": {"value": {"type": "number"}}}})

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            **_SERIES_RULES,
            "examples": [
                {
                    "subject_id": "S01",
                    "unit": "Cel",
                    "start": "2024-03-01T00:00:00+01:00",
                    "interval_minutes": 5,
                    "values": [36.4, 36.5, None, 36.6, 36.6, 36.7, 36.7, 36.8, 36.8, 36.9],
                }
            ]
        },
    )


class ArtefactPublic(BaseModel):
    kind: Literal["detachment", "spike"]
    first_slot: int
    last_slot: int
    start: datetime = Field(description="time of the first slot, in the series' zone")
    n_slots: int


class SeriesSummary(BaseModel):
    id: str
    subject_id: str | None
    unit: str = Field(description="unit of the upload; values are stored in Cel")
    zone: str | None = Field(default=None, description="the series' zone: an IANA name, or the UTC offset of its "
                                                       "first timestamp (+01:00)")
    start: datetime = Field(description="time of the first slot, in the series' zone")
    end: datetime
    interval_minutes: float
    span_minutes: float
    n_samples: int = Field(description="grid length, missing samples included")
    n_observed: int
    missing_samples: int = Field(description="missing slots (not measured, absent, or artefacts)")
    gaps: int = Field(description="runs of missing samples")
    dst_notes: list[str] = Field(default=[], description="daylight-saving events met: UTC offset changes, "
                                                         "skipped or repeated wall times and how they were read")
    resampled_from: int | None = Field(default=None, description="with resample: the samples averaged onto the "
                                                                 "grid; else null")
    samples_per_slot_max: int | None = Field(default=None, description="with resample: most samples in one slot")
    artefacts: list[ArtefactPublic] = Field(default=[], description="runs of slots marked missing as artefacts")
    artefact_slots: int = Field(default=0, description="slots marked missing as artefacts")
    skipped: list[FieldErrorPublic] = Field(default=[], description="input items of this subject left out on "
                                                                    "purpose (e.g. entered-in-error), at most 50")
    skipped_count: int = 0
    created_at: datetime


class SeriesPublic(SeriesSummary):
    values: list[float | None] = Field(description="the grid in Cel; null = missing")
    samples_per_slot: list[int] | None = Field(default=None, description="with resample: the samples averaged "
                                                                         "into each slot")


class SubjectStatus(BaseModel):
    """What became of one subject of an upload."""

    subject_id: str | None
    status: Literal["stored", "rejected"]
    series_id: str | None = None
    error: ProblemPublic | None = Field(default=None, description="why the subject was rejected (422 problem)")


class SeriesCreated(BaseModel):
    ids: list[str] = Field(description="the stored series, in the order of the file")
    items: list[SeriesSummary] = Field(description="summaries of the stored series")
    subjects: list[SubjectStatus] = Field(default=[], description="every subject of the upload: the stored ones "
                                                                  "(in the order of the file), then the "
                                                                  "rejected ones with their reasons")
    skipped: list[FieldErrorPublic] = Field(default=[], description="input items that belong to no series "
                                                                    "(e.g. FHIR entries that are not body "
                                                                    "temperatures), at most 50")


# ----------------------------------------------------------------------------- configs
class ThetaIn(_In):
    lambda_: FiniteFloat = Field(default=1e-4, alias="lambda", description="per minute")
    sigma: FiniteFloat = Field(default=1e-4, description="Cel")
    noise_std: PositiveFinite | None = Field(
        default=None, description="Cel, with noise 'estimate': the start of sqrt(R); the model's start on the "
                                  "series when absent")


class BoundsIn(_In):
    lambda_: tuple[FiniteFloat, FiniteFloat] | None = Field(default=None, alias="lambda")
    sigma: tuple[FiniteFloat, FiniteFloat] | None = None
    noise_std: tuple[PositiveFinite, PositiveFinite] | None = Field(
        default=None, description="Cel, with noise 'estimate': the bounds of sqrt(R); from the floor of the data's "
                                  "resolution when absent")


class ModelConfigCreate(_In):
    """A named, reusable model configuration (see README for every field)."""

    name: Text200 | None = None
    model: Literal["drcm4"] = "drcm4"
    tau: Minutes | None = Field(default=None, description="minutes; the series interval when absent")
    period: Minutes = Field(default=1440.0, description="circadian period, minutes")
    noise: Literal["estimate", "fixed"] | None = Field(
        default=None, description='"estimate": the noise variance R is a parameter of the fit, reported as '
                                  'theta.noise_std (the default when neither R nor noise_std is given); "fixed": '
                                  "R or noise_std, the paper's R = 0.125^2 when neither is given")
    R: PositiveFinite | None = Field(default=None, description="measurement noise variance, Cel^2 (fixes the noise)")
    noise_std: PositiveFinite | None = Field(
        default=None, description="measurement noise std, Cel (R = std^2; fixes the noise)")
    prior: Literal["auto", "diffuse", "paper", "explicit"] = "auto"
    u_star: FiniteFloat | None = Field(default=None, description="daily mean of the 'paper' prior, Cel (36.0)")
    x0bar: list[FiniteFloat] | None = Field(default=None, min_length=4, max_length=4,
                                            description="explicit prior mean (4)")
    Pi0: list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]] | None = Field(
        default=None, min_length=4, max_length=4, description="explicit prior covariance (4x4)")
    theta0: ThetaIn | None = Field(default=None, description="start of the search; default lambda=1e-4, sigma=1e-4")
    bounds: BoundsIn | None = None
    method: Literal["aqf", "mle"] = "aqf"
    optimizer: Literal["least_squares", "scoring", "lbfgsb", "gradient"] | None = Field(
        default=None, description="least_squares (aqf default) or scoring (mle default); lbfgsb, gradient for both")
    identification_window: Text200 | None = Field(
        default=None, description='e.g. "first 24 h", "first 288 samples"; whole series when absent'
    )
    harmonics: int | Literal["auto"] = Field(
        default=1, description='harmonics of the circadian wave (1 = the 4dDRCM); "auto": fit 1, 2, 3 and the '
                               'drifting daily mean, choose by BIC (result model_choice)')
    timezone: str | None = Field(
        default=None, max_length=64,
        description="IANA zone (e.g. Europe/Berlin) of the local calendar days of the per-day rows (`days`: a day "
                    "across a daylight-saving change has 23 or 25 hours); default the series' zone")

    model_config = ConfigDict(
        extra="forbid",
        populate_by_name=True,
        json_schema_extra={
            # R or noise_std, not both, and neither with noise "estimate"; x0bar and Pi0 with prior
            # "explicit" only (and required there); u_star with prior "paper" only
            # (a field given as null counts as absent)
            "not": {"required": ["R", "noise_std"],
                    "properties": {"R": {"type": "number"}, "noise_std": {"type": "number"}}},
            "allOf": [
                {"if": {"properties": {"noise": {"const": "estimate"}}, "required": ["noise"]},
                 "then": {"properties": {"R": {"type": "null"}, "noise_std": {"type": "null"}}}},
                {"if": {"properties": {"prior": {"const": "explicit"}}, "required": ["prior"]},
                 "then": {"required": ["x0bar", "Pi0"],
                          "properties": {"x0bar": {"type": "array"}, "Pi0": {"type": "array"}}},
                 "else": {"properties": {"x0bar": {"type": "null"}, "Pi0": {"type": "null"}}}},
                {"if": {"properties": {"prior": {"const": "paper"}}, "required": ["prior"]},
                 "else": {"properties": {"u_star": {"type": "null"}}}},
            ],
            "examples": [
                {"name": "paper", "model": "drcm4", "prior": "auto", "method": "aqf",
                 "identification_window": "first 24 h"}
            ]
        },
    )


class ModelConfigPublic(BaseModel):
    id: str
    name: str | None
    created_at: datetime
    config: dict[str, Any] = Field(description="the normalized configuration")


# ----------------------------------------------------------------------------- jobs
def _one_of(id_field: str, inline_field: str) -> dict[str, Any]:
    """Exactly one of a stored record's id and an inline payload (null counts as absent)."""
    return {"oneOf": [
        {"required": [id_field], "properties": {id_field: {"type": "string"}, inline_field: {"type": "null"}}},
        {"required": [inline_field], "properties": {inline_field: {"type": "object"}, id_field: {"type": "null"}}}]}


class JobCreate(_In):
    """One job: a stored series (`series_id`) or one given here (`series`), with a stored config or one given here."""

    series_id: RecordId | None = None
    series: SeriesCreate | None = None
    config_id: RecordId | None = None
    config: ModelConfigCreate | None = None
    callback_url: str | None = Field(default=None, max_length=2000,
                                     description="POSTed a signed job.finished event when the job has finished")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"allOf": [
        _one_of("series_id", "series"), _one_of("config_id", "config")]})


class WebhookAttempt(BaseModel):
    attempt: int
    at: str
    status_code: int | None
    error: str | None
    duration_ms: float
    delivered: bool


class WebhookPublic(BaseModel):
    url: str
    state: Literal["pending", "sending", "done"]
    attempts: list[WebhookAttempt]


class JobLinks(BaseModel):
    self: str
    result: str


class JobPublic(BaseModel):
    id: str
    status: JobStatus
    series_id: str
    config_id: str
    batch_id: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    error: ProblemPublic | None
    links: JobLinks
    webhook: WebhookPublic | None = Field(default=None, description="the callback and its delivery attempts")


class JobPage(BaseModel):
    items: list[JobPublic]
    next_cursor: str | None


# ----------------------------------------------------------------------------- batches
class BatchCreate(_In):
    jobs: list[JobCreate] = Field(min_length=1)


class BatchItem(BaseModel):
    """What became of one job of a batch (one subject of an upload)."""

    subject_id: str | None
    status: Literal["submitted", "rejected"]
    job_id: str | None = None
    series_id: str | None = None
    error: ProblemPublic | None = Field(default=None, description="why the subject was rejected (422 problem)")


class BatchCreated(BaseModel):
    id: str
    job_ids: list[str]
    series_ids: list[str]
    submitted: int = Field(description="jobs submitted")
    rejected: int = Field(description="subjects rejected (see items)")
    items: list[BatchItem] = Field(description="every job or subject: the submitted ones (in the order of the "
                                               "input), then the rejected ones with their reasons")
    links: dict[str, str]


class BatchPublic(BaseModel):
    id: str
    created_at: datetime
    total: int
    counts: dict[str, int]
    progress: float = Field(description="finished jobs / total")
    done: bool
    links: dict[str, str]
    webhook: WebhookPublic | None = Field(default=None, description="the callback and its delivery attempts")


# ----------------------------------------------------------------------------- results
class ThetaPair(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    lambda_: float | None = Field(alias="lambda")
    sigma: float | None
    noise_std: float | None = Field(default=None, description='the measurement noise std sqrt(R), Cel (only when '
                                                              '"noise" is "estimate")')
    drift: float | None = Field(default=None, description="the drifting daily mean's std of change per day, Cel "
                                                          "(only for that model)")


class BoolPair(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    lambda_: bool = Field(alias="lambda")
    sigma: bool
    noise_std: bool | None = Field(default=None, description="true also on the floor the data's resolution sets")
    drift: bool | None = None


class FitWarningPublic(BaseModel):
    code: Literal[WARNING_CODES] = Field(description="stable, for programs")  # type: ignore[valid-type]
    message: str = Field(description="for a person")


class Track(BaseModel):
    times: list[str]
    values: list[float | None]
    std: list[float | None]


class DailyMean(BaseModel):
    value: float | None
    std: float | None
    track: Track
    smoothed_value: float | None = Field(
        default=None, description="the daily mean over the whole series given all of it (fixed-interval smoother), "
                                  "Cel; over one local day of a constant mean the last filtered value, which the "
                                  "smoother's average equals in exact arithmetic (to about 1e-13 C)")
    smoothed_std: float | None = Field(default=None, description="its standard deviation, Cel")
    smoothed_track: Track | None = Field(
        default=None, description="per sample: the smoothed daily mean and its std (varies with a drifting mean)")


class Circadian(BaseModel):
    times: list[str]
    curve: list[float | None]
    predicted_curve: list[float | None]
    component: list[float | None]
    amplitude: float | None
    acrophase_clock: str | None = Field(description="HH:MM of the peak in the series' zone (its start's offset)")
    acrophase_clock_utc: str | None = Field(default=None, description="HH:MM of the peak in UTC")
    acrophase_minutes: float | None = Field(description="minutes after local midnight")
    times_utc: list[str] = Field(default=[], description="the times of the samples in UTC (times: in the series' "
                                                         "zone, with the offset in force then)")
    smoothed_curve: list[float | None] | None = Field(
        default=None, description="per sample: the fitted curve given the whole series (fixed-interval smoother)")


class Whiteness(BaseModel):
    statistic: float | None
    p_value: float | None
    lags: int | None
    mean: float | None
    variance: float | None


class Diagnostics(BaseModel):
    whiteness: Whiteness
    standardized_innovations: list[float | None]


class BatchResultRow(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    job_id: str
    subject_id: str | None
    status: JobStatus
    lambda_: float | None = Field(alias="lambda")
    lambda_se: float | None
    sigma: float | None
    sigma_se: float | None
    noise_std: float | None = Field(description='Cel, when the noise was estimated ("noise": "estimate")')
    noise_std_se: float | None
    daily_mean: float | None
    daily_mean_std: float | None
    amplitude: float | None
    acrophase_clock: str | None = Field(description="local clock time HH:MM of the peak of the fitted wave")
    cosinor_mesor: float | None
    cosinor_amplitude: float | None
    cosinor_acrophase_clock: str | None
    whiteness_p: float | None
    converged: bool | None
    warnings: str | None = Field(description="warning codes separated by ';'")
    error: str | None = Field(description="why a failed job failed")


class BatchResultsPage(BaseModel):
    items: list[BatchResultRow]
    next_cursor: str | None


class CosinorSummary(BaseModel):
    mesor: float | None = Field(description="rhythm-adjusted mean, Cel")
    amplitude: float | None = Field(description="half the peak-to-trough range of the fitted cosine, Cel")
    acrophase_clock: str | None = Field(description="local clock time HH:MM of the peak (the series' own offset)")
    acrophase_minutes: float | None = Field(description="minutes after local midnight of the peak")
    std_errors: dict[str, float | None] = Field(description="HAC (Newey-West) standard errors; delta method for "
                                                            "amplitude and acrophase")
    ci95: dict[str, list[float | str] | None] = Field(
        description="95 % intervals [lo, hi] of mesor, amplitude, acrophase_minutes and acrophase_clock (may wrap "
                    "past midnight: lo > hi; null when the interval covers the whole cycle)")
    p_value: float | None = Field(description="Wald test of no rhythm (amplitude 0)")
    maxlags: int = Field(description="Bartlett lag window (Andrews' AR(1) bandwidth), samples")
    n_observed: int
    method: str


class DayPublic(BaseModel):
    date: str = Field(description="local calendar date, YYYY-MM-DD, in the config's timezone (default the series' "
                                  "zone: its IANA zone, else the UTC offset of its start)")
    daily_mean: float | None = Field(description="average of the smoothed daily mean over the day, Cel (with a "
                                                 "constant daily mean: the level of the step scan's model, the "
                                                 "steps in force added)")
    daily_mean_std: float | None
    change: float | None = Field(default=None, description="daily_mean minus the previous day's, Cel (with a "
                                                           "constant daily mean: the step at this midnight, 0 "
                                                           "where the scan found none)")
    change_std: float | None = None
    amplitude: float | None
    acrophase_clock: str | None
    n_observed: int
    n_samples: int


class StepPublic(BaseModel):
    date: str = Field(description="the first local day at the new level, YYYY-MM-DD")
    size: float | None = Field(description="the new level minus the previous one, Cel")
    std: float | None = Field(description="its standard error, Cel")
    ci_low: float | None = Field(description="95 % interval of the size: size - 1.96 std")
    ci_high: float | None
    statistic: float | None = Field(description="the likelihood-ratio statistic that admitted the step")


class StepScanPublic(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    false_step_rate: float = Field(description="the nominal share of series without a step in which the scan "
                                               "finds one (family-wise over the midnights)")
    threshold: float | None = Field(description="the statistic a step must exceed (null: no candidate midnight)")
    candidates: int = Field(description="local midnights scanned (measured samples on both sides)")
    theta: ThetaPair = Field(description="theta of the model the days rows come from (MLE on the whole series)")
    found: list[StepPublic]


class ModelChoicePublic(BaseModel):
    harmonics: int
    drift: bool
    loglike: float | None
    bic: float | None
    whiteness_p: float | None


class ResultPublic(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    job_id: str
    series_id: str
    config_id: str
    unit: str = "Cel"
    zone: str | None = Field(default=None, description="the series' zone the local times are given in")
    theta: ThetaPair
    std_errors: ThetaPair
    method: str
    optimizer: str
    objective: float | None
    gradient_norm: float | None
    iterations: int
    evaluations: int
    converged: bool
    message: str
    on_bound: BoolPair
    scale_calibrated: bool = Field(
        default=False, description="AQF only: sigma was not identified by the AQF and was fixed by the "
                                   "innovation scale (see message)")
    warnings: list[FitWarningPublic] = Field(
        default_factory=list, description="what to know before trusting this fit; a fit with warnings still "
                                          "succeeded")
    identification_samples: int
    n_samples: int
    model: dict[str, Any]
    daily_mean: DailyMean
    circadian: Circadian
    diagnostics: Diagnostics
    cosinor: CosinorSummary | None = Field(
        default=None, description="least-squares cosinor of the same series with HAC intervals, for comparison")
    days: list[DayPublic] | None = Field(
        default=None, description="one row per local calendar day when the series spans more than one")
    model_choice: list[ModelChoicePublic] | None = Field(
        default=None, description='every candidate of "harmonics": "auto", in the order fitted; the smallest BIC won')
    steps: StepScanPublic | None = Field(
        default=None, description="the steps of a constant daily mean at local midnights (aqf.scan_steps) when the "
                                  "series spans more than one local day; its model gives the days rows. null for "
                                  "one day or a drifting mean")
