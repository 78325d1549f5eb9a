"""The work of the service, without the web framework: the routes and ``aqf fit`` call it.

* :mod:`.ingest` -- uploads (JSON, CSV) -> normalized series payloads; one entry point,
  :func:`~.ingest.read_series`, dispatching on the media type.
* :mod:`.configs` -- a config request -> the normalized config; the :mod:`aqf` model and
  fit options built from it, the library's errors named as the request names its fields.
* :mod:`.specs` -- job specs (ids or inline payloads) -> validated pairs -> queued jobs.
* :mod:`.jobs` -- :func:`~.jobs.run_job`, the one job function (every executor runs it as
  :func:`~.jobs.run_job_stored`, its result in the form the store keeps).
* :mod:`.results` -- the result document of a job and the problem document of a failure.
* :mod:`.keys` -- API keys: made (shown once, stored as a hash) and checked.
"""
