"""Imported once by the fork server: load ``aqf`` and warm it up before any worker is forked.

``aqf.warmup()`` compiles (or loads) the kernels; one tiny job then touches every lazy import
and first-call path of ``identify``/``estimate``. Each worker is a fork of this process, so
neither the first job of a worker nor a worker replaced after a cancel, timeout or crash pays
for any of it.
"""

from .worker import warmup


def _exercise() -> None:
    try:
        import aqf

        from ..domain.jobs import run_job_stored

        model = aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2, u_star=36.0)
        z = aqf.simulate(model, theta=(0.01, 0.3), n=72, seed=0)
        series = {"start": "2024-01-01T00:00:00+00:00", "interval_minutes": 5.0,
                  "values": [float(v) for v in z], "n_samples": len(z)}
        run_job_stored(series, {})
    except Exception:  # warming up is an optimisation only
        pass


warmup()
_exercise()
