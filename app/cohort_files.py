"""What ``aqf submit`` and ``aqf fit --out`` share: progress on stderr and safe per-subject file names.

Progress is a bar (rich) on a terminal and plain lines otherwise (logs, CI, pipes);
``NO_COLOR`` turns colours off. It shows ids and counts only, never values.
"""

from __future__ import annotations

import os
import re
import sys
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Mapping, TextIO

__all__ = ["FINISHED", "Progress", "file_stem"]

FINISHED = ("succeeded", "failed", "canceled")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def file_stem(subject: str | None, fallback: str, used: set[str]) -> str:
    """A file name from a subject id, never a path (ids are user text); unique within ``used``."""
    stem = _UNSAFE.sub("_", subject or "").strip("._") or fallback
    if stem in used:
        stem = f"{stem}_{fallback}"
    used.add(stem)
    return stem


@dataclass
class Progress:
    """Progress of a cohort on ``stream``: a rich bar on a terminal, else a plain line per change."""

    stream: TextIO = field(default_factory=lambda: sys.stderr)
    _bar: Any = None
    _task: Any = None
    _last: str = ""

    def __post_init__(self):
        if self.stream.isatty() and os.environ.get("TERM") != "dumb":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn, TimeElapsedColumn

            console = Console(file=self.stream, no_color="NO_COLOR" in os.environ)
            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), console=console)
            self._bar.start()

    def update(self, label: str, total: int, counts: Mapping[str, int]) -> None:
        finished = sum(counts.get(s, 0) for s in FINISHED)
        text = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()) if n)
        if self._bar is not None:
            if self._task is None:
                self._task = self._bar.add_task(label, total=total, counts=text)
            self._bar.update(self._task, completed=finished, counts=text)
        elif text != self._last:
            self.stream.write(f"{label}: {finished}/{total} finished ({text})\n")
            self.stream.flush()
        self._last = text

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def warning_counts_line(counts: Mapping[str, int], command: str) -> str:
    """How many fits carry each warning code, for stderr ("" without warnings); the codes per
    subject are in summary.csv, the messages in each result."""
    if not counts:
        return ""
    listed = ", ".join(f"{n} {code}" for code, n in sorted(counts.items()))
    return f"{command}: warnings: {listed} (per subject in summary.csv)\n"


def fit_cohort(specs: list, out, stream: TextIO = sys.stderr) -> dict[str, int]:
    """Run every job of ``specs`` here and write the files ``aqf submit --out`` writes.

    One ``<subject>.json`` (the result document) and ``<subject>.svg`` (the plot) per
    subject that succeeds, and ``summary.csv`` with a row per subject (a failed one with
    its reason). Returns the counts per status.
    """
    import json

    import aqf
    import aqf.plot

    from .domain.jobs import run_job
    from .domain.results import failure_document
    from .render.table import csv_lines, summary_row

    out.mkdir(parents=True, exist_ok=True)
    counts = {"queued": len(specs), "succeeded": 0, "failed": 0}
    progress, rows, used, warned = Progress(stream), [], set(), Counter()
    try:
        for k, spec in enumerate(specs, start=1):
            subject = spec.series.get("subject_id")
            stem = file_stem(subject, f"subject-{k}", used)
            try:
                result, job = run_job(spec.series, spec.config), {"id": stem, "status": "succeeded"}
            except aqf.AqfError as exc:
                result, job = None, {"id": stem, "status": "failed", "error": failure_document(exc)}
            if result is not None:
                (out / f"{stem}.json").write_text(json.dumps({"subject_id": subject, **result}, allow_nan=False))
                svg = aqf.plot.render_svg(aqf.plot.plot_data_from_result(result, spec.series))
                (out / f"{stem}.svg").write_bytes(svg)
                warned.update(w["code"] for w in result["warnings"])
            rows.append(summary_row(job, result, subject))
            counts["queued"] -= 1
            counts[job["status"]] += 1
            progress.update("aqf fit", len(specs), counts)
    finally:
        progress.close()
    stream.write(warning_counts_line(warned, "aqf fit"))
    with (out / "summary.csv").open("w", encoding="utf-8", newline="") as f:
        f.writelines(csv_lines(rows))
    return counts
