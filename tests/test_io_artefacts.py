"""Artefact marking: injected probe detachments are found, clean simulated days are left alone."""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.errors import InputError
from aqf.io import ArtefactRules, find_artefacts, read_csv

MODEL = aqf.Drcm4(u_star=36.0)
TAU = 5.0
DAYS = 100
#: a sample counts as damaged by a detachment when the injected reading is this far below the body
DAMAGED_CEL = 0.5


def _clean_day(k):
    return aqf.simulate(MODEL, (0.01, 0.3), 288, seed=k)


def _detach(z, rng):
    """A probe that loses contact: it falls towards room temperature with a thermistor time
    constant of minutes, stays off 30-180 min, then rewarms within minutes once reattached."""
    n = len(z)
    length = int(rng.integers(6, 37))
    onset = int(rng.integers(10, n - length - 10))
    ambient = rng.uniform(20.0, 28.0)
    cool, warm = rng.uniform(2.0, 10.0), rng.uniform(1.0, 3.0)
    out = z.copy()
    t = np.arange(1, length + 1) * TAU
    out[onset:onset + length] = ambient + (z[onset - 1] - ambient) * np.exp(-t / cool)
    deficit = z[onset + length - 1] - out[onset + length - 1]
    after = np.arange(1, n - onset - length + 1) * TAU
    out[onset + length:] = z[onset + length:] - deficit * np.exp(-after / warm)
    return out


def test_no_false_positive_on_clean_simulated_days():
    flagged = [int(find_artefacts(_clean_day(k), TAU)[0].sum()) for k in range(DAYS)]
    assert sum(flagged) == 0


def test_injected_detachments_are_found():
    rng = np.random.default_rng(20261213)
    damaged = found = false_pos = episodes_found = 0
    for k in range(DAYS):
        z = _clean_day(k)
        dirty = _detach(z, rng)
        mask, runs = find_artefacts(dirty, TAU)
        harm = (z - dirty) > DAMAGED_CEL
        damaged += harm.sum()
        found += (mask & harm).sum()
        touched = (z - dirty) > 1e-9
        false_pos += (mask & ~touched).sum()
        episodes_found += any(r.kind == "detachment" for r in runs)
    recall = found / damaged
    assert recall >= 0.95, recall
    assert episodes_found == DAYS
    assert false_pos == 0


def test_isolated_spikes_are_marked_and_keep_leaves_them():
    z = _clean_day(3).copy()
    z[100] += 2.5
    z[200] -= 2.5
    mask, runs = find_artefacts(z, TAU)
    assert np.flatnonzero(mask).tolist() == [100, 200]
    assert [r.kind for r in runs] == ["spike", "spike"]
    stamps = [f"2024-03-01T{h:02d}:{m:02d}:00Z" for h in range(24) for m in range(0, 60, 5)]
    text = "time,temperature\n" + "\n".join(f"{t},{v:.3f}" for t, v in zip(stamps, z))
    marked = read_csv(text, unit="Cel").one()
    assert np.isnan(marked.values[[100, 200]]).all() and marked.n_artefact_slots == 2
    assert [(a.kind, a.first_slot) for a in marked.artefacts] == [("spike", 100), ("spike", 200)]
    kept = read_csv(text, unit="Cel", artefacts="keep").one()
    assert np.isfinite(kept.values).all() and kept.artefacts == ()


def test_a_fall_at_physiological_speed_is_not_an_artefact():
    # 0.2 Cel/min for 10 min (ice-water immersion speed) stays; 0.6 Cel/min over 1 Cel is a detachment
    slow = np.r_[np.full(20, 37.0), 37.0 - 0.2 * TAU * np.arange(1, 3), np.full(20, 36.0)]
    assert not find_artefacts(slow, TAU)[0].any()
    fast = np.r_[np.full(20, 37.0), 37.0 - 0.6 * TAU, np.full(5, 33.5), np.full(20, 37.0)]
    mask, runs = find_artefacts(fast, TAU)
    assert np.flatnonzero(mask).tolist() == list(range(20, 26)) and runs[0].kind == "detachment"


def test_rules_are_checked():
    with pytest.raises(InputError) as e:
        ArtefactRules(max_fall_rate=-1.0)
    assert e.value.field == "artefacts.max_fall_rate"
    with pytest.raises(InputError) as e:
        read_csv("time,temperature\n2024-03-01T00:00:00Z,36\n", unit="Cel", artefacts="drop")
    assert e.value.field == "artefacts"
