"""Browser safety: Host allow-list, CORS off unless configured, security headers, /docs without a CDN,
and a deadline for the request headers (a real server and a raw socket)."""

from __future__ import annotations

import re
import socket
import time

import pytest
from app_helpers import LiveServer, NullExecutor, app_client, app_null_executor, assert_problem  # noqa: F401


def client(tmp_path, **kw):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'b.sqlite3'}", workers=1, auth="disabled", **kw)
    return TestClient(create_app(settings, executor=NullExecutor()), base_url="http://127.0.0.1")


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.2", "[::2]:80", ""])
def test_hosts_outside_the_allow_list_are_refused(tmp_path, host):
    with client(tmp_path) as c:
        assert_problem(c.get("/v1/jobs", headers={"host": host}), 400, "host")


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.1:8000", "localhost:1", "[::1]:8000", "LOCALHOST"])
def test_loopback_hosts_are_answered(tmp_path, host):
    with client(tmp_path) as c:
        assert c.get("/v1/jobs", headers={"host": host}).status_code == 200


def test_configured_hosts(tmp_path):
    with client(tmp_path, allowed_hosts=["aqf.lab.example"]) as c:
        assert c.get("/healthz", headers={"host": "aqf.lab.example:443"}).status_code == 200
        assert_problem(c.get("/healthz", headers={"host": "127.0.0.1"}), 400, "host")


def test_cors_is_off_unless_configured(tmp_path):
    origin = {"origin": "https://elsewhere.example"}
    with client(tmp_path) as c:
        r = c.get("/v1/jobs", headers=origin)
        assert "access-control-allow-origin" not in r.headers
        pre = c.options("/v1/jobs", headers={**origin, "access-control-request-method": "POST"})
        assert "access-control-allow-origin" not in pre.headers
    with client(tmp_path, cors_origins=["https://notebook.lab.example"]) as c:
        ok = {"origin": "https://notebook.lab.example"}
        assert c.get("/v1/jobs", headers=ok).headers["access-control-allow-origin"] == ok["origin"]
        assert "access-control-allow-origin" not in c.get("/v1/jobs", headers=origin).headers


def test_security_headers_on_every_answer(app_client):
    for r in (app_client.get("/v1/jobs"), app_client.get("/v1/jobs/nothing"), app_client.get("/healthz"),
              app_client.post("/v1/series", content="{", headers={"content-type": "application/json"})):
        assert r.headers["x-content-type-options"] == "nosniff"
        assert r.headers["content-security-policy"].startswith("default-src 'none'")
        assert "frame-ancestors 'none'" in r.headers["content-security-policy"]
        assert re.fullmatch(r"[0-9a-f]{16}", r.headers["x-request-id"])


def test_docs_load_only_from_this_server(app_client):
    r = app_client.get("/docs")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert "script-src 'self'" in r.headers["content-security-policy"]
    refs = re.findall(r'(?:src|href)="([^"]+)"', r.text)
    assert refs and all(ref.startswith("/") for ref in refs), refs
    assert "<script>" not in r.text  # no inline script: the CSP allows none
    for ref in refs:
        asset = app_client.get(ref)
        assert asset.status_code == 200 and len(asset.content) > 10, ref
    assert app_client.get("/openapi.json").status_code == 200


def test_slow_headers_are_cut_off(tmp_path):
    server = LiveServer(f"sqlite:///{tmp_path / 's.sqlite3'}", tmp_path / "s.log", workers=1, AQF_AUTH="disabled",
                        AQF_HEADER_TIMEOUT_SECONDS="1").start()
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            t0 = time.monotonic()
            closed = False
            for byte in b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 40:
                try:
                    s.sendall(bytes([byte]))
                except OSError:
                    closed = True
                    break
                s.settimeout(0.2)
                try:
                    if s.recv(1024) == b"":
                        closed = True
                        break
                except socket.timeout:
                    pass
            assert closed, "a client trickling its headers kept the connection"
            assert time.monotonic() - t0 < 8
        # a client that sends its request at once is served, also after the deadline on a kept-alive connection
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            for _ in range(2):
                s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                answer = b""
                while not answer.endswith(b'{"status":"ok"}'):
                    chunk = s.recv(4096)
                    assert chunk, answer
                    answer += chunk
                assert answer.startswith(b"HTTP/1.1 200")
                time.sleep(0.5)
    finally:
        server.stop()
