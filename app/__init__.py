"""The REST batch service around :mod:`aqf`: FastAPI app, domain, job store, worker pool."""
