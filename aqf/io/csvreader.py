"""CSV as thermometers and data pipelines write it.

Separators, decimal commas, column names, units, time formats and time zones vary by device;
:func:`read_csv` reads them all into :class:`~aqf.io.Recording` s, one per subject.

Rules (decided, not guessed from content where a mistake would go unnoticed):

* **separator**: of tab, ``;`` and ``,`` the one that occurs most often in the header line
  (ties in that order); the header must name at least the time and value columns.
* **decimal comma**: only with a ``;`` or tab separator, and only when value cells contain
  ``,`` and none contains ``.`` (``36,5`` is 36.5; a file mixing both is refused). With a
  ``,`` separator a decimal comma could only be quoted and is refused as not a number.
* **time format**: given (``rfc3339`` by default), never inferred: an epoch number and a
  wall time each get an error that names the ``time_format`` to give.
* **missing values**: an empty cell, ``NA``, ``N/A``, ``NaN``, ``null`` (any case).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from itertools import groupby, repeat

import numpy as np

from ..errors import InputError, InputErrors
from .artefacts import ArtefactRules
from .cells import ByteColumn, split_ascii
from .cohort import build_recordings
from .grid import DEFAULT_TOLERANCE, MAX_SLOT_RATIO, MAX_SLOTS
from .recording import ReadOptions, ReadResult, build_recording, read_subjects
from .source import read_text
from .timeparse import dst_notes, parse_times, zone_info
from .units import ucum_unit

__all__ = ["read_csv", "detect_separator", "uses_decimal_comma"]

_MISSING = frozenset({"", "na", "n/a", "nan", "null"})
_SEPARATORS = ("\t", ";", ",")


def detect_separator(header: str) -> str:
    """The separator of a CSV from its header line (see the module rules)."""
    counts = [header.count(sep) for sep in _SEPARATORS]
    best = max(counts)
    if best == 0:
        raise InputError("cannot find the separator: the header has no tab, ';' or ',' "
                         f"(found {header[:80]!r})", field="csv")
    return _SEPARATORS[counts.index(best)]


def uses_decimal_comma(cells: list[str], separator: str) -> bool:
    """Whether the value cells are written with a decimal comma (see the module rules)."""
    if separator == ",":
        return False
    joined = "\x00".join(cells)
    if "," not in joined:
        return False
    if "." in joined:
        raise InputError("the value column mixes decimal points and decimal commas", field="csv")
    return True


def _split(lines: list[str], separator: str, width: int, line_numbers, quoted: bool) -> list[list[str]]:
    """Columns of the data lines. Unquoted files at C speed, quoted ones by the csv module."""
    if not quoted:
        counts = list(map(str.count, lines, repeat(separator)))
        if counts.count(width - 1) == len(counts):
            flat = separator.join(lines).split(separator)
            return [flat[j::width] for j in range(width)]
    rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=separator))
    bad = [(f"line {line_numbers[i]}", f"malformed CSV: {len(r)} cells, the header has {width}")
           for i, r in enumerate(rows) if len(r) != width]
    if bad:
        raise InputErrors(bad[:100], f"malformed CSV: {len(bad)} line(s) with the wrong number of cells; "
                                     f"first: {bad[0][0]}: {bad[0][1]}")
    return [list(col) for col in zip(*rows)] if rows else [[] for _ in range(width)]


def _column(header: list[str], name: str, field: str, required: bool = True) -> int | None:
    key = name.strip().lower()
    if key in header:
        return header.index(key)
    if required:
        raise InputError(f"the header has no {name!r} column (found {', '.join(header) or 'nothing'}); "
                         f"give {field}=", field=field)
    return None


def _values(cells, decimal_comma: bool):
    """Floats (NaN missing) and the (row, reason) of cells that are not numbers."""
    if isinstance(cells, ByteColumn):
        if decimal_comma:
            return _values(cells.as_list(), decimal_comma)
        values, read = cells.decimals()  # the usual cells, from their digits; the others as strings
        rest = np.flatnonzero(~read)
        if not len(rest):
            return values, []
        rest_values, rest_bad = _values([cells[int(i)] for i in rest], False)
        values[rest] = rest_values
        return values, [(int(rest[i]), reason) for i, reason in rest_bad]
    if not decimal_comma:
        try:  # the usual file: every cell a number, parsed in C
            values = np.array(cells, dtype=float)
        except ValueError:
            pass
        else:
            if not np.isnan(values).any() and not np.isinf(values).any():
                return values, []
    stripped = [c.strip() for c in cells]
    if decimal_comma:
        stripped = [c.replace(",", ".") for c in stripped]
    cleaned = ["nan" if c.lower() in _MISSING else c for c in stripped]
    try:
        values = np.array(cleaned, dtype=float)
    except ValueError:
        values = np.full(len(cleaned), np.nan)
        bad = []
        for i, c in enumerate(cleaned):
            try:
                values[i] = float(c)
            except ValueError:
                bad.append((i, f"{cells[i]!r} is not a number"))
        return values, bad + [(int(i), "infinite value") for i in np.flatnonzero(np.isinf(values))]
    return values, [(int(i), "infinite value") for i in np.flatnonzero(np.isinf(values))]


@dataclass(frozen=True)
class _Groups:
    """The subjects of a file in order of first appearance, and their rows."""

    labels: list  # ids as written, stripped (blank: None)
    rows: list  # per subject: a slice (one run of rows), or the indices when it comes in several runs
    of_row: np.ndarray  # the subject of each row
    order: np.ndarray | None  # the rows grouped by subject (None: the file is already grouped)
    bounds: np.ndarray  # subject g has the rows order[bounds[g]:bounds[g + 1]]


def _runs(subjects):
    """(cell, first row, length) of each run of equal consecutive subject ids."""
    if isinstance(subjects, ByteColumn):
        return subjects.runs()
    out, position = [], 0
    for label, run in groupby(subjects):  # at C speed (files are mostly sorted)
        length = len(list(run))
        out.append((label, position, length))
        position += length
    return out


def _groups(subjects, n: int) -> _Groups:
    """Group the rows by subject: a run-length split of a grouped file; a file whose subjects come
    in several runs gets their rows in input order within each subject."""
    if subjects is None:
        return _Groups([None], [slice(0, n)], np.zeros(n, dtype=np.int64), None, np.array([0, n]))
    runs: dict[str, list] = {}
    for label, position, length in _runs(subjects):
        runs.setdefault(label.strip(), []).append((position, length))
    of_row = np.empty(n, dtype=np.int64)
    labels, rows = [], []
    for g, (label, parts) in enumerate(runs.items()):
        # one run (a sorted file): a slice, so the columns are views, not copies
        if len(parts) == 1:
            (start, length), = parts
            part = slice(start, start + length)
        else:
            part = np.concatenate([np.arange(start, start + length) for start, length in parts])
        of_row[part] = g
        labels.append(label or None)
        rows.append(part)
    bounds = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum([r.stop - r.start if isinstance(r, slice) else len(r) for r in rows], out=bounds[1:])
    grouped = all(isinstance(r, slice) for r in rows) and all(r.start == bounds[g] for g, r in enumerate(rows))
    order = None if grouped else np.concatenate([np.arange(r.start, r.stop) if isinstance(r, slice) else r
                                                 for r in rows])
    return _Groups(labels, rows, of_row, order, bounds)


def read_csv(source, *, time_column: str = "time", value_column: str = "temperature",
             subject_column: str | None = None, unit: str | None = None, timezone: str | None = None,
             time_format: str = "rfc3339", interval_minutes: float | None = None, resample: bool = False,
             artefacts: str = "mark", artefact_rules: ArtefactRules | None = None,
             tolerance: float = DEFAULT_TOLERANCE, max_slots: int = MAX_SLOTS,
             max_slot_ratio: float = MAX_SLOT_RATIO) -> ReadResult:
    """Read a CSV of body temperatures into one regular series per subject.

    Parameters
    ----------
    source : path, bytes, str or file object
        UTF-8 (with or without BOM) or UTF-16 with BOM. A ``str`` with a line break is the
        CSV itself, one without a file path.
    time_column, value_column : str
        Header names (case-insensitive) of the timestamps and the temperatures.
    subject_column : str, optional
        Header name of the subject id; by default a ``subject_id`` column if there is one,
        else the whole file is one series.
    unit : str, optional
        ``Cel``/``[degF]`` or a synonym (``C``, ``°C``, ``degC``, ``F``, ...); else a
        ``unit`` column must give it.
    timezone : str, optional
        IANA zone: required with ``time_format="local"``; otherwise the zone the series is
        shown in (default: the offset of its first timestamp, or UTC for epoch times).
    time_format : {"rfc3339", "local", "epoch_s", "epoch_ms"}
    interval_minutes : float, optional
        tau; inferred from the timestamps when not given.
    resample : bool
        Average irregular samples onto the grid of ``interval_minutes``
        (:func:`aqf.io.grid.resample_mean`) instead of refusing them.
    artefacts : {"mark", "keep"}
        Mark probe detachments and isolated spikes missing (:mod:`aqf.io.artefacts`), or keep them.
    artefact_rules, tolerance, max_slots, max_slot_ratio
        Thresholds; see :class:`~aqf.io.ArtefactRules` and :mod:`aqf.io.grid`.

    Returns
    -------
    ReadResult
        ``.recordings`` (one :class:`~aqf.io.Recording` per good subject, in order of first
        appearance) and ``.errors`` (one :class:`~aqf.io.SubjectError` per subject that cannot
        be read: bad rows, irregular sampling, ...).

    Raises
    ------
    InputError
        Problems of the whole file: encoding, separator, header, unknown options, a
        malformed line (InputErrors listing them).
    """
    options = ReadOptions(interval_minutes, resample, artefacts, artefact_rules or ArtefactRules(), tolerance,
                          max_slots, max_slot_ratio)
    unit_given = ucum_unit(unit) if unit is not None else None
    zone = zone_info(timezone) if timezone is not None else None
    table = _table(read_text(source, field="csv"), time_column, value_column, subject_column)
    columns, line_numbers = table.columns, table.line_numbers
    si, ui = table.subject, table.unit
    groups = _groups(columns[si] if si is not None else None, len(line_numbers))
    group_of_row = groups.of_row
    times = parse_times(columns[table.time], time_format, timezone_name=timezone, groups=group_of_row)
    value_cells = columns[table.value]
    values, bad_values = _values(value_cells, uses_decimal_comma(value_cells, table.separator))
    row_problems: dict[int, list] = {}
    for i, reason in times.bad:
        row_problems.setdefault(int(group_of_row[i]), []).append((i, f"{time_column}", reason))
    for i, reason in bad_values:
        row_problems.setdefault(int(group_of_row[i]), []).append((i, f"{value_column}", reason))
    unit_cells = columns[ui] if ui is not None else None
    units = [_unit_or_none(unit_given, unit_cells, rows) for rows in groups.rows]
    ready = _clean_subjects(groups, times, values, units, options, zone,
                            eligible=[g not in row_problems for g in range(len(groups.rows))])

    def build(subject_id, part):
        g, rows = part
        if ready[g] is not None:
            return ready[g]
        problems = row_problems.get(g)
        if problems:
            problems.sort()
            raise InputErrors([(f"line {line_numbers[i]}.{col}", reason) for i, col, reason in problems[:100]],
                              f"{len(problems)} bad row(s); first: line {line_numbers[problems[0][0]]}: "
                              f"{problems[0][2]}")
        subject_unit = _subject_unit(unit_given, unit_cells, rows)
        return build_recording(
            subject_id, times.seconds[rows], times.offset_minutes[rows], values[rows], subject_unit, options,
            zone=zone, where=time_column,
            notes=dst_notes(times.fold[rows], zone.key) if times.fold is not None else (),
            time_names=lambda i: f"line {line_numbers[rows][i]}.{time_column}",
            value_names=lambda i: f"line {line_numbers[rows][i]}.{value_column}")

    parts = [(sid, (g, rows)) for g, (sid, rows) in enumerate(zip(groups.labels, groups.rows))]
    recordings, errors = read_subjects(parts, build)
    return ReadResult(tuple(recordings), tuple(errors))


def _clean_subjects(groups: _Groups, times, values: np.ndarray, units: list, options: ReadOptions, zone,
                    eligible: list) -> list:
    """The recordings of the subjects that read cleanly, built at once (:func:`aqf.io.cohort.build_recordings`);
    None for each other subject."""
    def grouped(column):
        return column if groups.order is None else column[groups.order]

    notes = [()] * len(groups.rows)
    if times.fold is not None:
        fold = grouped(times.fold)
        for g in np.flatnonzero(np.logical_or.reduceat(fold != 0, groups.bounds[:-1])).tolist():
            notes[g] = tuple(dst_notes(fold[groups.bounds[g]:groups.bounds[g + 1]], zone.key))
    return build_recordings(groups.labels, groups.bounds, grouped(times.seconds), grouped(times.offset_minutes),
                            grouped(values), units, options, zone=zone, notes=notes, eligible=eligible)


@dataclass(frozen=True)
class _Table:
    """The cells of a CSV by column, with the positions of the columns that matter."""

    separator: str
    columns: list
    line_numbers: np.ndarray  # of each data row in the file, from 1
    time: int
    value: int
    subject: int | None
    unit: int | None


def _table(text: str, time_column: str, value_column: str, subject_column: str | None) -> _Table:
    """Split a CSV text into columns; the header names the ones read (see the module rules)."""
    first_break = text.find("\n")
    first_line = (text if first_break < 0 else text[:first_break]).rstrip("\r")
    if first_line.strip() and "\r" not in first_line:  # the usual file: split on its bytes if it can be
        separator = detect_separator(first_line)
        header = _header(first_line, separator)
        columns = split_ascii(text, first_line, separator, len(header)) if len(header) >= 2 else None
        if columns is not None:
            return _named_columns(header, separator, columns, np.arange(2, len(columns[0]) + 2), time_column,
                                  value_column, subject_column)
    lines = text.splitlines()
    line_numbers = np.arange(1, len(lines) + 1)
    if "" in lines or (lines and not lines[0].strip()):
        keep = [i for i, line in enumerate(lines) if line.strip()]
        lines = [lines[i] for i in keep]
        line_numbers = line_numbers[keep]
    if not lines:
        raise InputError("empty CSV: no header and no rows", field="csv")
    separator = detect_separator(lines[0])
    header = _header(lines[0], separator)
    _named_columns(header, separator, None, None, time_column, value_column, subject_column)
    if len(lines) == 1:
        raise InputError("empty series: the CSV has a header but no rows", field="csv")
    columns = _split(lines[1:], separator, len(header), line_numbers[1:], quoted='"' in text)
    return _named_columns(header, separator, columns, line_numbers[1:], time_column, value_column, subject_column)


def _header(line: str, separator: str) -> list[str]:
    header = [h.strip().strip('"').strip().lower() for h in next(csv.reader([line], delimiter=separator))]
    if len(set(header)) != len(header):
        raise InputError("malformed CSV: duplicate column names in the header", field="csv")
    return header


def _named_columns(header, separator, columns, line_numbers, time_column, value_column, subject_column) -> _Table:
    """The table with the positions of the columns read (InputError naming the option of a missing one)."""
    ti = _column(header, time_column, "time_column")
    vi = _column(header, value_column, "value_column")
    si = (_column(header, subject_column, "subject_column") if subject_column is not None
          else _column(header, "subject_id", "subject_column", required=False))
    ui = _column(header, "unit", "unit", required=False)
    return _Table(separator, columns, line_numbers, ti, vi, si, ui)


def _unit_or_none(unit_given, unit_cells, rows) -> str | None:
    """The subject's unit, or None when it has a unit problem (its error comes from :func:`_subject_unit`)."""
    try:
        return _subject_unit(unit_given, unit_cells, rows)
    except InputError:
        return None


def _subject_unit(unit_given, unit_cells, rows) -> str:
    if unit_cells is None:
        if unit_given is None:
            raise InputError("unit missing: give unit='Cel' or unit='[degF]' (or a 'unit' column)", field="unit")
        return unit_given
    found = {u.strip() for u in (unit_cells[rows] if isinstance(rows, slice) else [unit_cells[i] for i in rows])}
    codes = {ucum_unit(u, field="unit") for u in found}
    if len(codes) > 1:
        raise InputError(f"several units for one subject: {sorted(found)}", field="unit")
    (code,) = codes
    if unit_given is not None and unit_given != code:
        raise InputError(f"unit {unit_given!r} contradicts the unit column {code!r}", field="unit")
    return code
