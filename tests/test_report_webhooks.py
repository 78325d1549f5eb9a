"""Webhook deliveries: signatures checked by the standardwebhooks package, retries, address guard."""

from __future__ import annotations

import base64
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from app.webhooks import WebhookError, check_callback_url, deliver, parse_secret

standardwebhooks = pytest.importorskip("standardwebhooks")

SECRET = "whsec_" + base64.b64encode(b"k" * 32).decode()


class Receiver:
    """A local HTTP receiver answering the given status codes in turn (the last one repeats)."""

    def __init__(self, statuses):
        self.statuses, self.requests = list(statuses), []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = self.rfile.read(int(self.headers["content-length"]))
                outer.requests.append((dict(self.headers), body))
                status = outer.statuses.pop(0) if len(outer.statuses) > 1 else outer.statuses[0]
                self.send_response(status)
                self.send_header("content-length", "0")
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver_500_500_200():
    r = Receiver([500, 500, 200])
    yield r
    r.close()


def test_signed_delivery_retried_on_500_and_verified_independently(receiver_500_500_200):
    r = receiver_500_500_200
    delays = []
    payload = {"type": "job.finished", "data": {"id": "job_1", "status": "succeeded"}}
    attempts = deliver(r.url, payload, secret=SECRET, message_id="msg_job_1", allow_private=True,
                       base_delay=0.5, sleep=delays.append)
    assert [a["status_code"] for a in attempts] == [500, 500, 200]
    assert [a["delivered"] for a in attempts] == [False, False, True]
    assert delays == [0.5, 1.0]  # exponential backoff
    verifier = standardwebhooks.Webhook(SECRET)
    for headers, body in r.requests:
        lower = {k.lower(): v for k, v in headers.items()}
        assert lower["webhook-id"] == "msg_job_1"  # the same id on every retry
        assert verifier.verify(body, lower) == payload
    tampered = r.requests[-1][1].replace(b"succeeded", b"failed")
    with pytest.raises(standardwebhooks.WebhookVerificationError):
        verifier.verify(tampered, {k.lower(): v for k, v in r.requests[-1][0].items()})


def test_a_client_error_is_final_and_attempts_are_bounded():
    r = Receiver([410])
    try:
        attempts = deliver(r.url, {"a": 1}, secret=SECRET, message_id="m", allow_private=True, sleep=lambda s: None)
        assert [a["status_code"] for a in attempts] == [410]
    finally:
        r.close()
    r = Receiver([503])
    try:
        attempts = deliver(r.url, {"a": 1}, secret=SECRET, message_id="m", allow_private=True, max_attempts=3,
                           sleep=lambda s: None)
        assert [a["status_code"] for a in attempts] == [503, 503, 503] and not attempts[-1]["delivered"]
    finally:
        r.close()


def test_unreachable_receiver_records_the_error():
    attempts = deliver("http://127.0.0.1:9/hook", {"a": 1}, secret=SECRET, message_id="m", allow_private=True,
                       max_attempts=2, sleep=lambda s: None, timeout=2)
    assert len(attempts) == 2 and attempts[0]["status_code"] is None and attempts[0]["error"]


@pytest.mark.parametrize("url", ["http://127.0.0.1/x", "http://10.1.2.3/x", "http://[::1]/x", "http://169.254.169.254/",
                                 "http://[::ffff:192.168.0.1]/", "http://localhost/x", "ftp://example.org/",
                                 "http://user:pw@example.org/", "/relative"])
def test_private_and_malformed_callbacks_are_refused(url):
    with pytest.raises(WebhookError) as info:
        check_callback_url(url)
    assert info.value.field == "callback_url"


def test_private_callbacks_need_the_setting_and_refusal_is_an_attempt():
    check_callback_url("http://127.0.0.1:8080/x", allow_private=True)
    attempts = deliver("http://127.0.0.1:9/x", {"a": 1}, secret=SECRET, message_id="m", max_attempts=1)
    assert attempts[0]["status_code"] is None and "private" in attempts[0]["error"]


def test_secrets_must_be_standard():
    assert parse_secret(SECRET) == b"k" * 32
    for bad in ("plain", "whsec_!!!", "whsec_" + base64.b64encode(b"short").decode()):
        with pytest.raises(WebhookError):
            parse_secret(bad)
