"""The layers of the service: the domain and the problem documents import no web framework."""

from __future__ import annotations

import subprocess
import sys

from app_helpers import REPO

DOMAIN_MODULES = ["app.problems", "app.domain.ingest", "app.domain.configs", "app.domain.specs",
                  "app.domain.results", "app.domain.jobs"]


def test_domain_imports_without_fastapi():
    # a None entry in sys.modules makes any import of fastapi or starlette fail
    code = ("import sys\nsys.modules['fastapi'] = None\nsys.modules['starlette'] = None\n"
            + "".join(f"import {m}\n" for m in DOMAIN_MODULES))
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
