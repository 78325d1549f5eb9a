"""HTML reports of results: self-contained pages (inline CSS and images, no script).

``job_report_html(result, series, job=..., config=...)`` and
``cohort_report_html(batch, subjects)`` take plain data (the stored documents) and return
the page as text; the plots come from :mod:`aqf.plot`, so they are the pictures a
library user draws.
"""

from .cohort import cohort_report_html
from .job import diagnostics, job_report_html

__all__ = ["cohort_report_html", "diagnostics", "job_report_html"]
