"""A series as read from a file: the regular grid in Cel and the report of how it was read.

:func:`build_recording` is the one path from timestamped samples of one subject to a
:class:`Recording`, used by every reader: order and grid (or resampling), size limits,
units, range, artefacts, daylight-saving notes. (:func:`aqf.io.cohort.build_recordings`
applies the same rules to the subjects of a file that read cleanly, all at once, and leaves
every other subject to it.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone, tzinfo
from typing import Callable

import numpy as np

from ..errors import AqfError, InputError, InputErrors
from .artefacts import ARTEFACT_MODES, Artefact, ArtefactRules, find_artefacts
from .grid import (DEFAULT_TOLERANCE, MAX_SLOT_RATIO, MAX_SLOTS, IrregularSamplingError, check_grid_size,
                   count_gaps, grid_values, place_on_grid, resample_mean)
from .timeparse import utc_datetime
from .units import PHYSIOLOGICAL_RANGE_CEL, to_celsius

__all__ = ["Recording", "SubjectError", "ReadResult", "ReadOptions", "build_recording"]


@dataclass(frozen=True, eq=False)
class Recording:
    """One subject's series on the model grid.

    Attributes
    ----------
    subject_id : str or None
        As given in the file (FHIR: the subject reference), an opaque label.
    start : datetime
        Time of slot 0, aware, in the series' own zone.
    interval_minutes : float
        tau.
    values : (n,) float
        Cel; NaN where missing (not measured, absent, artefact).
    unit : str
        UCUM unit the values were written in (``"Cel"`` or ``"[degF]"``).
    zone : str
        IANA zone name, or the fixed UTC offset (``"+01:00"``) of the first sample.
    n_observed, missing, gaps : int
        Observed slots, missing slots, runs of missing slots (after artefact marking).
    dst_notes : tuple of str
        Daylight-saving events met (changes of UTC offset, repeated or skipped wall times).
    resampled_from : int or None
        With resampling: how many samples were averaged onto the grid; else None.
    samples_per_slot : (n,) int or None
        With resampling: observed samples averaged into each slot.
    artefacts : tuple of Artefact
        Runs of slots marked missing as artefacts (``artefacts="mark"``).
    skipped : tuple of (str, str)
        (field, reason) of input items left out on purpose (e.g. entered-in-error).
    """

    subject_id: str | None
    start: datetime
    interval_minutes: float
    values: np.ndarray
    unit: str
    zone: str
    n_observed: int
    missing: int
    gaps: int
    dst_notes: tuple = ()
    resampled_from: int | None = None
    samples_per_slot: np.ndarray | None = None
    artefacts: tuple = ()
    skipped: tuple = ()

    @property
    def n_samples(self) -> int:
        return len(self.values)

    def slot_time(self, k: int) -> datetime:
        """Time of slot k in the series' zone. The grid runs in UTC: the step is added to the
        UTC time (aware arithmetic within one zone would add wall-clock time and be an hour off
        after a daylight-saving change)."""
        utc = self.start.astimezone(timezone.utc) + timedelta(minutes=self.interval_minutes * k)
        return utc.astimezone(self.start.tzinfo)

    @property
    def end(self) -> datetime:
        """Time of the last slot."""
        return self.slot_time(self.n_samples - 1)

    @property
    def n_artefact_slots(self) -> int:
        return sum(a.n_slots for a in self.artefacts)

    def times_utc(self) -> np.ndarray:
        """(n,) ``datetime64[ms]`` UTC times of the slots."""
        t0 = np.datetime64(self.start.astimezone(timezone.utc).replace(tzinfo=None), "ms")
        step = np.timedelta64(round(self.interval_minutes * 60000), "ms")
        return t0 + step * np.arange(self.n_samples)

    def summary(self) -> dict:
        """JSON-ready report (no values): what was read and how."""
        return {
            "subject_id": self.subject_id,
            "unit": self.unit,
            "zone": self.zone,
            "start": self.start.isoformat(),
            "end": self.end.isoformat(),
            "interval_minutes": self.interval_minutes,
            "span_minutes": self.interval_minutes * (self.n_samples - 1),
            "n_samples": self.n_samples,
            "n_observed": self.n_observed,
            "missing_samples": self.missing,
            "gaps": self.gaps,
            "dst_notes": list(self.dst_notes),
            "resampled_from": self.resampled_from,
            "samples_per_slot_max": None if self.samples_per_slot is None else int(self.samples_per_slot.max()),
            "artefacts": [{"kind": a.kind, "first_slot": a.first_slot, "last_slot": a.last_slot,
                           "start": self.slot_time(a.first_slot).isoformat(),
                           "n_slots": a.n_slots} for a in self.artefacts],
            "artefact_slots": self.n_artefact_slots,
            "skipped": [{"field": f, "reason": r} for f, r in self.skipped],
        }


@dataclass(frozen=True)
class SubjectError:
    """A subject that could not be read: its id and every (field, reason)."""

    subject_id: str | None
    items: tuple

    @property
    def field(self) -> str:
        return self.items[0][0]

    @property
    def reason(self) -> str:
        return self.items[0][1]

    def as_error(self) -> InputErrors:
        label = "the series" if self.subject_id is None else f"subject {self.subject_id!r}"
        return InputErrors(self.items, f"{label} cannot be read; {len(self.items)} problem(s), first: "
                                       f"{self.field}: {self.reason}")


@dataclass(frozen=True)
class ReadResult:
    """What a reader returns: the subjects read and the subjects refused, in input order.

    A bad subject never hides the good ones; ``skipped`` lists input items that belong to no
    series on purpose (e.g. Observations entered in error).
    """

    recordings: tuple
    errors: tuple
    skipped: tuple = ()

    def __iter__(self):
        return iter(self.recordings)

    def __len__(self) -> int:
        return len(self.recordings)

    def raise_errors(self) -> None:
        """Raise one InputErrors listing every (field, reason) of every refused subject, if any
        (for callers that accept a file only whole)."""
        if self.errors:
            items = [item for error in self.errors for item in error.items]
            raise InputErrors(items, f"{len(self.errors)} subject(s) cannot be read; {len(items)} problem(s), "
                                     f"first: {items[0][0]}: {items[0][1]}")

    def one(self) -> Recording:
        """The only series; raises its error when it could not be read, InputError if several."""
        if self.errors and not self.recordings and len(self.errors) == 1:
            raise self.errors[0].as_error()
        if len(self.recordings) != 1 or self.errors:
            raise InputError(f"expected one series, found {len(self.recordings)} read and "
                             f"{len(self.errors)} refused", field="subject_id")
        return self.recordings[0]


@dataclass(frozen=True)
class ReadOptions:
    """How samples become a series (shared by the readers).

    interval_minutes : tau, or None to infer it from the timestamps.
    resample : average irregular samples onto the grid instead of refusing them.
    artefacts : ``"mark"`` (artefact slots become missing) or ``"keep"``.
    artefact_rules : thresholds, see :mod:`aqf.io.artefacts`.
    tolerance, max_slots, max_slot_ratio : see :mod:`aqf.io.grid`.
    """

    interval_minutes: float | None = None
    resample: bool = False
    artefacts: str = "mark"
    artefact_rules: ArtefactRules = field(default_factory=ArtefactRules)
    tolerance: float = DEFAULT_TOLERANCE
    max_slots: int = MAX_SLOTS
    max_slot_ratio: float = MAX_SLOT_RATIO

    def __post_init__(self):
        iv = self.interval_minutes
        if iv is not None and not (isinstance(iv, (int, float)) and np.isfinite(iv) and 0 < iv <= 1440):
            raise InputError(f"interval_minutes must be a number in (0, 1440], got {iv!r}", field="interval_minutes")
        if self.artefacts not in ARTEFACT_MODES:
            raise InputError(f"artefacts must be 'mark' or 'keep', got {self.artefacts!r}", field="artefacts")
        if not (0 < self.tolerance < 0.5):
            raise InputError("tolerance must be in (0, 0.5)", field="tolerance")
        if not (self.max_slots >= 1 and self.max_slot_ratio >= 1):
            raise InputError("max_slots and max_slot_ratio must be >= 1", field="max_slots")


def _format_offset(minutes: float) -> str:
    sign = "-" if minutes < 0 else "+"
    h, m = divmod(int(round(abs(minutes))), 60)
    return f"{sign}{h:02d}:{m:02d}"


def _offset_notes(seconds: np.ndarray, offsets: np.ndarray) -> list[str]:
    change = ((offsets[1:] != offsets[:-1]) & np.isfinite(offsets[1:])).nonzero()[0] + 1
    return [f"UTC offset changes from {_format_offset(offsets[i - 1])} to {_format_offset(offsets[i])} at "
            f"{utc_datetime(seconds[i]).isoformat()} (daylight saving); the grid runs on in UTC"
            for i in change[:20]]


def build_recording(subject_id, seconds, offsets_minutes, raw_values, unit: str, options: ReadOptions, *,
                    zone: tzinfo | None, time_names: Callable[[int], str], value_names: Callable[[int], str],
                    where: str, sort: bool = False, notes=(), skipped=()) -> Recording:
    """One subject's samples -> :class:`Recording` (raises InputError/InputErrors).

    Parameters
    ----------
    seconds : (n,) float
        Sample times, seconds since the epoch (UTC).
    offsets_minutes : (n,) float
        UTC offset each time was written with (NaN if none).
    raw_values : (n,) float
        In ``unit``, NaN missing.
    zone : tzinfo, optional
        The series' zone (IANA); None: the fixed offset of the first sample.
    time_names, value_names : callable
        Field of sample i in errors.
    sort : bool
        Sort by time first (FHIR entries have no order); else the input order must increase.
    """
    seconds = np.asarray(seconds, dtype=float)
    raw = np.asarray(raw_values, dtype=float)
    offsets = np.asarray(offsets_minutes, dtype=float)
    order = None
    if sort and len(seconds):
        order = np.argsort(seconds, kind="stable")
        seconds, raw, offsets = seconds[order], raw[order], offsets[order]
        names_t, names_v = time_names, value_names
        time_names = lambda i: names_t(int(order[i]))  # noqa: E731
        value_names = lambda i: names_v(int(order[i]))  # noqa: E731
    if len(seconds) and not (_FIRST_SECOND <= seconds.min() and seconds.max() <= _LAST_SECOND):
        raise InputError("the series does not lie within the years 1-9999 (check the time column and "
                         "the time_format)", field=where)
    cel = to_celsius(raw, unit)
    _check_range(cel, raw, unit, value_names, lower=options.artefacts == "keep")
    start_s, interval, values, resampled_from, counts = _to_grid(seconds, cel, options, time_names, where)
    _check_calendar(start_s, interval, len(values), where)
    found: list[Artefact] = []
    if options.artefacts == "mark":
        mask, found = find_artefacts(values, interval, options.artefact_rules)
        values[mask] = np.nan
    n_observed = int(np.isfinite(values).sum())
    if n_observed == 0:
        reason = "every value is missing" + (" or an artefact" if found else "")
        raise InputError(f"empty series: {reason}", field=where)
    if zone is None:
        zone_label = _format_offset(offsets[0]) if np.isfinite(offsets[0]) else "+00:00"
        zone = timezone(timedelta(minutes=float(offsets[0]) if np.isfinite(offsets[0]) else 0.0))
    else:
        zone_label = getattr(zone, "key", None) or str(zone)
    values.setflags(write=False)
    return Recording(
        subject_id=subject_id,
        start=utc_datetime(start_s).astimezone(zone),
        interval_minutes=float(interval),
        values=values,
        unit=unit,
        zone=zone_label,
        n_observed=n_observed,
        missing=len(values) - n_observed,
        gaps=count_gaps(values),
        dst_notes=tuple(notes) + tuple(_offset_notes(seconds, offsets)),
        resampled_from=resampled_from,
        samples_per_slot=counts,
        artefacts=tuple(found),
        skipped=tuple(skipped),
    )


def _to_grid(seconds, cel, options: ReadOptions, time_names, where):
    """(start seconds, tau, grid values, resampled_from, samples per slot): placed on the
    regular grid, or averaged onto it when irregular and ``options.resample``."""
    resampled_from = counts = None
    try:
        placement = place_on_grid((seconds - seconds[0]) / 60.0 if len(seconds) else seconds,
                                  interval_minutes=options.interval_minutes, tolerance=options.tolerance,
                                  names=time_names, where=where)
    except IrregularSamplingError:
        if not options.resample:
            raise
        if options.interval_minutes is None:
            raise InputError("irregular sampling: resampling needs the model grid's interval_minutes",
                             field="interval_minutes") from None
        start_s, values, counts = resample_mean(seconds, cel, options.interval_minutes, max_slots=options.max_slots,
                                                max_slot_ratio=options.max_slot_ratio, field=where)
        interval = float(options.interval_minutes)
        resampled_from = int(np.isfinite(cel).sum())
    else:
        interval = placement.interval_minutes
        check_grid_size(placement.size, int(np.isfinite(cel).sum()), interval, max_slots=options.max_slots,
                        max_slot_ratio=options.max_slot_ratio, field=where)
        values = grid_values(placement.slots, cel, placement.size)
        start_s = seconds[0] + placement.origin_minutes * 60.0
    return start_s, interval, values, resampled_from, counts


#: 0001-01-01T00:00:00Z and 9999-12-31T23:59:59Z in seconds since the epoch: the datetime range
_FIRST_SECOND, _LAST_SECOND = -62135596800.0, 253402300799.0


def _check_calendar(start_s: float, interval: float, size: int, where: str) -> None:
    end_s = start_s + interval * 60.0 * (size - 1)
    if not (_FIRST_SECOND <= start_s and end_s <= _LAST_SECOND):
        raise InputError("the grid does not lie within the years 1-9999", field=where)


def _check_range(cel, raw, unit, names, *, lower: bool):
    """InputErrors for values no thermometer on a person reads (below only with artefacts kept:
    marking turns low values into detachments)."""
    lo, hi = PHYSIOLOGICAL_RANGE_CEL
    if not (cel > hi).any() and not (lower and (cel < lo).any()):  # NaN compares False
        return
    idx = ((cel > hi) | ((cel < lo) if lower else False)).nonzero()[0]
    if len(idx):
        def reason(i):
            conv = "" if unit == "Cel" else f" ({raw[i]:g} {unit} = {cel[i]:.2f} Cel)"
            return f"{cel[i]:.2f} Cel{conv} is outside the physiological range {lo:g}-{hi:g} Cel"
        items = [(names(int(i)), reason(i)) for i in idx[:100]]
        raise InputErrors(items, f"{len(idx)} value(s) outside {lo:g}-{hi:g} Cel; first: {items[0][0]}: {items[0][1]}")


def read_subjects(parts, build) -> tuple[list, list]:
    """Run ``build(part)`` for each subject; collect the recordings and the per-subject errors."""
    recordings, errors = [], []
    for subject_id, part in parts:
        try:
            recordings.append(build(subject_id, part))
        except InputErrors as e:
            errors.append(SubjectError(subject_id, tuple(e.items)))
        except AqfError as e:
            errors.append(SubjectError(subject_id, ((e.field or "series", str(e)),)))
    return recordings, errors
