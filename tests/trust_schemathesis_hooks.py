"""schemathesis hooks of tests/test_trust_schemathesis.py.

A generated Idempotency-Key is reused across different requests, which the API rightly
answers with 422 (tests/test_trust_idempotency.py covers the header): the fuzzer sends none.
"""

import schemathesis


@schemathesis.hook
def before_call(ctx, case, kwargs):
    for headers in (case.headers, (kwargs or {}).get("headers")):
        if headers:
            for name in [h for h in headers if h.lower() == "idempotency-key"]:
                headers.pop(name)
