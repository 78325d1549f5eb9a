"""A fit's result bit for bit: every field of FitResult over the seeded fits of
tests/reference/fit_cases.py equals the one recorded in tests/data/fit_results.json.

The file was recorded from the code before the fit's own steps (the optimizer's small
solves, the covariance, the warnings, the start candidates, the search lanes' checks) were
rewritten in plain floats (docs/performance.md, "The fit outside its passes"); the
rewrite is the same IEEE operations, so nothing may differ, not even the last bit of a
covariance or a word of a message.
"""

from __future__ import annotations

import json

import pytest

from reference.fit_cases import CASES, FIXTURE, fit, record

_EXPECTED = json.loads(FIXTURE.read_text())
#: The cases split in a few tests, so that parallel workers share them.
_CHUNKS = 6


def test_the_fixture_holds_every_case():
    assert sorted(_EXPECTED) == sorted(case.name for case in CASES)


@pytest.mark.parametrize("chunk", range(_CHUNKS))
def test_every_field_of_each_fit_is_the_recorded_one(chunk):
    for case in CASES[chunk::_CHUNKS]:
        got, expected = record(fit(case)), _EXPECTED[case.name]
        differ = {name: (got[name], expected[name]) for name in expected if got[name] != expected[name]}
        assert not differ, f"{case.name}: {differ}"
