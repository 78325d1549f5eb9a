"""The ``aqf`` command: ``aqf serve`` (the service), ``aqf worker`` (a Celery worker of the service),
``aqf fit`` (one job, no server), ``aqf simulate`` (demo data) and ``aqf submit`` (a cohort to a running
server)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, Literal, get_args, get_origin


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from . import logs
    from .main import create_app
    from .serving import protocol_with_header_timeout
    from .settings import get_settings

    from pydantic import ValidationError

    try:
        settings = get_settings()
    except ValidationError as e:
        sys.stderr.write(f"aqf serve: bad AQF_* settings:\n{e}\n")
        return 2
    logs.configure(args.log_level)
    refusal = serve_refusal(settings, args.host)
    if refusal is not None:
        logging.getLogger("app").error("refusing to start: %s", refusal)
        return 2
    if settings.auth == "disabled":
        logging.getLogger("app").warning("AQF_AUTH=disabled: every request is the tenant 'local', no key is "
                                         "asked for (allowed on the loopback address %s only)", args.host)
    # The port is bound before the app starts: a second server whose port is taken stops
    # here, before it has touched any job.
    try:
        sock = _bind(args.host, args.port)
    except OSError as e:
        logging.getLogger("app").error("refusing to start: cannot listen on %s:%d: %s", args.host, args.port,
                                       e.strerror or type(e).__name__)
        return 2
    app = create_app(settings)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level=args.log_level, access_log=args.access_log,
                            log_config=logs.log_config(args.log_level),
                            http=protocol_with_header_timeout(settings.header_timeout_seconds))
    uvicorn.Server(config).run(sockets=[sock])
    return 0


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def serve_refusal(settings: Any, host: str) -> str | None:
    """Why ``aqf serve`` must not start on ``host`` with ``settings``, or None.

    Without keys the service answers anyone who can reach it: that is allowed on a loopback
    address only. On any other address at least one active key must exist.
    """
    if settings.auth == "disabled":
        if not is_loopback(host):
            return f"AQF_AUTH=disabled is allowed on a loopback address only, not on {host}"
        return None
    if is_loopback(host):
        return None
    from .store import make_store

    store = make_store(settings.database_url)
    try:
        store.initialize()
        if store.count_active_api_keys() == 0:
            return (f"no active API key: binding {host} needs one (aqf keys create --name NAME), "
                    "or bind 127.0.0.1 with AQF_AUTH=disabled")
    finally:
        store.dispose()
    return None


def _keys(args: argparse.Namespace) -> int:
    """``aqf keys create|list|revoke``: the API keys in the store of ``AQF_DATABASE_URL``."""
    from .domain.keys import create_key, find_key
    from .settings import get_settings
    from .store import make_store

    store = make_store(get_settings().database_url)
    store.initialize()
    try:
        if args.keys_command == "create":
            try:
                record, key = create_key(store, name=args.name, tenant=args.tenant)
            except ValueError as e:
                sys.stderr.write(f"aqf keys create: {e}\n")
                return 2
            sys.stderr.write(f"key {record['id']} of tenant {record['tenant']!r}; it is shown only now:\n")
            sys.stdout.write(key + "\n")
        elif args.keys_command == "list":
            for k in store.list_api_keys():
                state = "active" if k["revoked_at"] is None else f"revoked {k['revoked_at'].isoformat()}"
                sys.stdout.write(f"{k['id']}\t{k['name']}\t{k['tenant']}\t{k['created_at'].isoformat()}\t{state}\n")
        else:
            found = find_key(store, args.key)
            if len(found) != 1:
                sys.stderr.write(f"aqf keys revoke: {len(found)} active keys match {args.key!r}; give the key id\n")
                return 2
            store.revoke_api_key(found[0]["id"])
            sys.stderr.write(f"key {found[0]['id']} ({found[0]['name']}) revoked\n")
    finally:
        store.dispose()
    return 0


def _bind(host: str, port: int):
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def _worker(args: argparse.Namespace) -> int:
    """A Celery worker: ``--concurrency`` processes, each with one BLAS thread and warm kernels."""
    import os
    import socket

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # before numpy is loaded
    from pydantic import ValidationError

    from . import logs
    from .executor.celery import QUEUE, configure_worker, make_celery
    from .executor.worker import DEFAULT_JOB_FUNCTION
    from .settings import get_settings

    try:
        settings = get_settings()
    except ValidationError as e:
        sys.stderr.write(f"aqf worker: bad AQF_* settings:\n{e}\n")
        return 2
    app = make_celery(settings)
    if args.ping:
        return _ping_worker(app, socket.gethostname())
    logs.configure(args.log_level)
    configure_worker(app, settings, args.job_function or DEFAULT_JOB_FUNCTION)
    concurrency = args.concurrency or settings.workers
    app.worker_main(["worker", f"--concurrency={concurrency}", f"--loglevel={args.log_level.upper()}", "-Q", QUEUE,
                     "--pool=prefork", "--without-gossip", "--without-mingle",
                     f"--hostname=aqf-{os.getpid()}@{socket.gethostname()}"])
    return 0


def _ping_worker(app, host: str) -> int:
    """Health check: 0 when a worker on this host answers a ping through the broker."""
    try:
        replies = app.control.ping(timeout=3.0)
    except Exception as e:  # noqa: BLE001 - the broker is down: unhealthy
        sys.stderr.write(f"aqf worker --ping: {type(e).__name__}\n")
        return 1
    ok = any(name.endswith("@" + host) for reply in replies for name in reply)
    if not ok:
        sys.stderr.write(f"aqf worker --ping: no worker on {host} answered\n")
    return 0 if ok else 1


#: Exit codes of ``aqf fit``: every subject fitted; some not; none (or the input unreadable).
EXIT_ALL_FITTED, EXIT_NONE_FITTED, EXIT_SOME_FAILED = 0, 2, 3


def _problem_json(e: Any) -> dict[str, Any]:
    return {"status": e.status, "title": e.title, "detail": e.detail, "errors": e.errors}


def _upload_options(args: argparse.Namespace) -> Any:
    """The :class:`~app.domain.ingest.UploadOptions` of the flags given (the names of the query)."""
    from .domain.ingest import UploadOptions

    given = {name: getattr(args, name) for name in UploadOptions.model_fields if getattr(args, name) is not None}
    return UploadOptions.model_validate(given)


def _media_type(args: argparse.Namespace) -> str:
    from .domain.ingest import CSV_FORMAT, FHIR_FORMAT

    fmt = args.format or ("fhir" if args.series.lower().endswith(".json") else "csv")
    return (FHIR_FORMAT if fmt == "fhir" else CSV_FORMAT).media_types[0]


def _report_not_fitted(rejected: list) -> None:
    for r in rejected:
        label = "the series" if r.subject_id is None else f"subject {r.subject_id!r}"
        sys.stderr.write(f"aqf fit: {label} not fitted: {r.problem.detail}\n")


def _report_warnings(results: list[dict[str, Any]]) -> None:
    """A fit's warnings on stderr (the JSON on stdout carries them too): a person reads them."""
    for result in results:
        subject = result.get("subject_id")
        label = "" if subject is None else f" (subject {subject!r})"
        for warning in result.get("warnings") or []:
            sys.stderr.write(f"aqf fit: warning{label}: {warning['code']}: {warning['message']}\n")


def _fit(args: argparse.Namespace) -> int:
    """The jobs of a file (one per subject) with one config, run here: the same domain calls as
    the service. Every subject that can be fitted is; each other one is reported on stderr."""
    from pydantic import ValidationError

    from .domain.configs import parse_config_json
    from .domain.ingest import Rejected, Upload, read_series, require_usable
    from .domain.jobs import run_job
    from .domain.results import day_table, failure_document
    from .domain.specs import pair_with_config
    from .problems import ProblemError, invalid, pydantic_errors
    from .settings import get_settings

    settings = get_settings()
    try:
        options = _upload_options(args)
        upload = Upload(_media_type(args), Path(args.series).read_bytes(), options)
        read = read_series(upload, tolerance=settings.sampling_tolerance)
        cfg_data: Any = {} if args.config is None else json.loads(Path(args.config).read_text(encoding="utf-8"))
        plan = pair_with_config(read.payloads, parse_config_json(cfg_data, prefix="config"))
        plan.rejected[:0] = read.rejected
        require_usable(len(plan.specs), plan.rejected)
        if args.out is not None:
            from .cohort_files import fit_cohort

            _report_not_fitted(plan.rejected)
            counts = fit_cohort(plan.specs, Path(args.out))
            sys.stdout.write(f"wrote {args.out}: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + "\n")
            if counts["succeeded"] == 0:
                return EXIT_NONE_FITTED
            return EXIT_SOME_FAILED if counts["failed"] or plan.rejected else EXIT_ALL_FITTED
    except ValidationError as e:
        json.dump(_problem_json(invalid(pydantic_errors(e.errors()))), sys.stderr, indent=2)
        sys.stderr.write("\n")
        return EXIT_NONE_FITTED
    except ProblemError as e:
        json.dump(_problem_json(e), sys.stderr, indent=2)
        sys.stderr.write("\n")
        return EXIT_NONE_FITTED
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        sys.stderr.write(f"aqf fit: {e}\n")
        return EXIT_NONE_FITTED
    out, failed = [], list(plan.rejected)
    for spec in plan.specs:
        subject = spec.series.get("subject_id")
        try:
            out.append({"subject_id": subject, **run_job(spec.series, spec.config)})
        except Exception as e:  # a job that fails is that subject's failure, as in the service
            doc = failure_document(e)
            failed.append(Rejected(subject, ProblemError(doc["status"], doc["detail"], errors=doc["errors"])))
    _report_not_fitted(failed)
    _report_warnings(out)
    if out:
        json.dump(out[0] if len(out) == 1 and not failed else out, sys.stdout,
                  indent=None if args.compact else 2, allow_nan=False)
        sys.stdout.write("\n")
    for result in out:  # the per-day rows for a reader, beside the JSON for a program
        sys.stderr.write(day_table(result, result.get("subject_id")))
    if not out:
        return EXIT_NONE_FITTED
    return EXIT_SOME_FAILED if failed else EXIT_ALL_FITTED


def _simulate(args: argparse.Namespace) -> int:
    """Synthetic cohort CSV (subject_id, time, temperature) from the 4dDRCM, for demos and tests."""
    from datetime import datetime, timedelta

    import aqf

    start = datetime.fromisoformat(args.start)
    if start.utcoffset() is None:
        sys.stderr.write("aqf simulate: --start needs a UTC offset (e.g. 2024-03-01T00:00:00+00:00)\n")
        return 2
    model = aqf.Drcm4(tau=args.interval_minutes, period=1440.0, R=0.125**2, u_star=args.u_star)
    n = int(round(args.days * 1440.0 / args.interval_minutes))
    out = sys.stdout
    out.write("subject_id,time,temperature\n")
    for i in range(args.subjects):
        z = aqf.simulate(model, theta=(args.lam, args.sigma), n=n, seed=args.seed + i)
        sid = f"{args.prefix}{i + 1:03d}"
        for k, v in enumerate(z):
            t = (start + timedelta(minutes=args.interval_minutes * k)).isoformat()
            out.write(f"{sid},{t},{v:.4f}\n")
    return 0


def _upload_flags(parser: argparse.ArgumentParser) -> None:
    """The reading options as flags, named as the query parameters (``--time-column`` or
    ``--time_column``); the help is the option's description."""
    from .domain.ingest import UploadOptions

    for name, info in UploadOptions.model_fields.items():
        flags = [f"--{name.replace('_', '-')}"] + ([f"--{name}"] if "_" in name else [])
        if info.annotation is bool:
            parser.add_argument(*flags, dest=name, action="store_const", const=True, default=None,
                                help=info.description)
        else:
            kind = float if name == "interval_minutes" else str
            choices = get_args(info.annotation) if get_origin(info.annotation) is Literal else None
            parser.add_argument(*flags, dest=name, type=kind, choices=choices, default=None, help=info.description)


def _submit(args: argparse.Namespace) -> int:
    from .client import submit

    return submit([Path(f) for f in args.files], server=args.server,
                  config=None if args.config is None else Path(args.config), wait_for=args.wait,
                  out=None if args.out is None else Path(args.out), token=os.environ.get("AQF_TOKEN"),
                  unit=args.unit)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="aqf", description="AQF identification of the daily body-temperature model")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="run the REST service (settings from AQF_* environment variables)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    s.add_argument("--access-log", action=argparse.BooleanOptionalAction, default=True)
    s.set_defaults(func=_serve)
    w = sub.add_parser("worker", help="run a Celery worker for AQF_EXECUTOR=celery (AQF_BROKER_URL, AQF_DATABASE_URL)")
    w.add_argument("--concurrency", type=int, default=None, help="worker processes (default AQF_WORKERS)")
    w.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    w.add_argument("--ping", action="store_true", help="health check: exit 0 if a worker on this host answers")
    w.add_argument("--job-function", default=None, help=argparse.SUPPRESS)  # stand-in job functions of the tests
    w.set_defaults(func=_worker)
    f = sub.add_parser("fit", help="fit every subject of a file without a server; JSON to stdout",
                       description="Exit codes: 0 every subject fitted; 3 some subjects could not be read or "
                                   "fitted (each reported on stderr); 2 none (the problem on stderr).")
    f.add_argument("series", metavar="SERIES", help="CSV (one series per subject) or FHIR R4 JSON (.json)")
    f.add_argument("--config", metavar="CONFIG.json", help="a model config as for POST /v1/model-configs")
    f.add_argument("--format", choices=["csv", "fhir"], help="the file's format (default: fhir for .json, else csv)")
    _upload_flags(f)
    f.add_argument("--compact", action="store_true", help="one-line JSON")
    f.add_argument("--out", metavar="DIR", help="write one JSON and one SVG plot per subject and summary.csv "
                                                "(as aqf submit --out), with progress on stderr")
    f.set_defaults(func=_fit)
    k = sub.add_parser("keys", help="API keys (in the store of AQF_DATABASE_URL)")
    ks = k.add_subparsers(dest="keys_command", required=True)
    kc = ks.add_parser("create", help="make a key and print it once (only its hash is stored)")
    kc.add_argument("--name", required=True, help="a name for the key (letters, digits, . _ -)")
    kc.add_argument("--tenant", help="the tenant whose data the key reaches (default: the name)")
    ks.add_parser("list", help="id, name, tenant, created, state of every key (never the key)")
    kr = ks.add_parser("revoke", help="revoke a key at once")
    kr.add_argument("key", metavar="ID_OR_NAME")
    k.set_defaults(func=_keys)
    m = sub.add_parser("simulate", help="write a synthetic multi-subject CSV to stdout (demo data)")
    m.add_argument("--subjects", type=int, default=1)
    m.add_argument("--days", type=float, default=1.0)
    m.add_argument("--interval-minutes", type=float, default=5.0)
    m.add_argument("--start", default="2024-03-01T00:00:00+00:00", help="RFC 3339 time of the first sample")
    m.add_argument("--seed", type=int, default=1, help="seed of the first subject (then +1, +2, ...)")
    m.add_argument("--lambda", dest="lam", type=float, default=0.01, help="true lambda, per minute")
    m.add_argument("--sigma", type=float, default=0.3, help="true sigma, Cel")
    m.add_argument("--u-star", type=float, default=36.0, help="true daily mean, Cel")
    m.add_argument("--prefix", default="S", help="subject id prefix")
    m.set_defaults(func=_simulate)
    c = sub.add_parser("submit", help="upload a cohort to a server as one batch; follow it and fetch the answers")
    c.add_argument("files", nargs="+", metavar="FILE", help="CSV (one or many subjects), series JSON or FHIR Bundle")
    c.add_argument("--server", required=True, metavar="URL", help="base URL of the service, e.g. http://host:8000")
    c.add_argument("--config", metavar="CONFIG.json", help="a model config as for POST /v1/model-configs")
    c.add_argument("--unit", choices=["Cel", "[degF]"], help="unit of CSV files without a unit column")
    c.add_argument("--wait", action="store_true", help="show progress until every job has finished")
    c.add_argument("--out", metavar="DIR", help="write one JSON and one SVG plot per subject and summary.csv "
                                                "(implies --wait)")
    c.set_defaults(func=_submit)
    args = p.parse_args(argv)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # e.g. `aqf simulate | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
