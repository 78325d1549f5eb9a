"""Artefacts of skin and core probes, found on the regular grid and marked missing.

Two kinds are recognised (values in Cel on the grid of interval tau):

* **probe detachment** - a probe that loses contact reads the ambient air: its value falls
  towards room temperature, far faster than a body cools, then stays low until the probe is
  reattached. A slot is part of a detachment when

  - its value is below ``floor`` (default 34 Cel, mild hypothermia) *and* more than
    ``min_drop`` below the median of the observed values within ``window_minutes``
    (default 60) on either side: a probe reading the room, not a body that drifted slowly
    below the floor (the paper's model at theta = (0.01, 0.3) goes below 34 Cel on 1.9 % of
    simulated days, down to 33.7 Cel, always slowly), or
  - it starts a fall of at least ``min_drop`` (default 1 Cel) from the previous observed
    value at a rate above ``max_fall_rate`` (default 0.5 Cel/min), together with the slots
    after it until the value is back within ``min_drop`` of the level before the fall, or
    has risen by ``min_drop`` from its trough and stopped rising fast (reattached and
    settled, while the body itself moved on during a long detachment).

  The rate: the fastest core cooling reported in people is whole-body immersion in ice
  water for exertional heat stroke, 0.15-0.35 Cel/min (Casa et al., Exerc. Sport Sci. Rev.
  35 (2007) 141-149; McDermott et al., J. Athl. Train. 44 (2009) 84-93); resting daily
  rhythms change by about 0.005 Cel/min. 0.5 Cel/min is above both; a detached
  thermistor (time constant of minutes in air) falls at 1-5 Cel/min. ``min_drop`` keeps the
  rule away from the measurement noise: with the paper's noise (std 0.125 Cel) the
  difference of two samples has std 0.18 Cel, so a 1 Cel fall is a 5.6-sigma event.
* **isolated spike** - one slot that differs from both observed neighbours by more than
  ``spike`` (default 1 Cel) in the same direction while the neighbours agree with each
  other within ``spike / 2``: the body cannot go there and come back within 2 tau.
  (With the paper's noise, a 1 Cel spike is 6.5 sigma of v_k - (v_{k-1} + v_{k+1}) / 2.)

The defaults give no false positive on 100 simulated days of the paper's model and find
injected detachments with recall >= 0.95 (tests/test_io_artefacts.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["ArtefactRules", "Artefact", "find_artefacts", "ARTEFACT_MODES"]

ARTEFACT_MODES = ("mark", "keep")


@dataclass(frozen=True)
class ArtefactRules:
    """Thresholds of :func:`find_artefacts` (all in Cel, Cel/min)."""

    floor: float = 34.0
    max_fall_rate: float = 0.5
    min_drop: float = 1.0
    spike: float = 1.0
    window_minutes: float = 60.0

    def __post_init__(self):
        for name in ("floor", "max_fall_rate", "min_drop", "spike", "window_minutes"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value)) or (name != "floor" and value <= 0):
                raise InputError(f"artefact rule {name} must be a finite positive number, got {value!r}",
                                 field=f"artefacts.{name}")


@dataclass(frozen=True)
class Artefact:
    """One run of consecutive artefact slots.

    Attributes
    ----------
    kind : {"detachment", "spike"}
    first_slot, last_slot : int
        Grid indices, inclusive.
    """

    kind: str
    first_slot: int
    last_slot: int

    @property
    def n_slots(self) -> int:
        return self.last_slot - self.first_slot + 1


def _runs(mask: np.ndarray, kind: str) -> list[Artefact]:
    if not mask.any():
        return []
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [Artefact(kind, int(a), int(b)) for a, b in zip(starts, ends)]


def _below_floor(values: np.ndarray, interval_minutes: float, rules: ArtefactRules) -> np.ndarray:
    low = values < rules.floor  # NaN compares False
    if not low.any():
        return low
    half = max(1, int(round(rules.window_minutes / interval_minutes)))
    padded = np.pad(values, half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)[low]
    local = np.nanmedian(windows, axis=1)
    low[np.flatnonzero(low)] = values[low] < local - rules.min_drop
    return low


def _detachments(values: np.ndarray, interval_minutes: float, rules: ArtefactRules) -> np.ndarray:
    mask = _below_floor(values, interval_minutes, rules)
    idx = np.flatnonzero(np.isfinite(values))
    if len(idx) < 2:
        return mask
    v = values[idx]
    fall = v[:-1] - v[1:]
    minutes = np.diff(idx) * interval_minutes
    onsets = np.flatnonzero((fall >= rules.min_drop) & (fall / minutes > rules.max_fall_rate)) + 1
    position = 0
    for k in onsets:  # few onsets: a loop over them, not over the samples
        if k < position:
            continue
        end = _episode_end(v, k, v[k - 1] - rules.min_drop, rules.min_drop)
        mask[idx[k:end]] = True
        position = end
    return mask


def _episode_end(v: np.ndarray, onset: int, level: float, min_drop: float) -> int:
    """First sample after a detachment onset that reads the body again: back within
    ``min_drop`` of the level before the fall, or risen by ``min_drop`` from the trough and
    no longer rising fast (the probe reattached and settled while the body moved on)."""
    trough = v[onset]
    for j in range(onset + 1, len(v)):
        if v[j] >= level or (v[j] - trough >= min_drop and v[j] - v[j - 1] < min_drop / 2):
            return j
        trough = min(trough, v[j])
    return len(v)


def _spikes(values: np.ndarray, rules: ArtefactRules) -> np.ndarray:
    mask = np.zeros(len(values), dtype=bool)
    idx = np.flatnonzero(np.isfinite(values))
    if len(idx) < 3:
        return mask
    v = values[idx]
    before, centre, after = v[:-2], v[1:-1], v[2:]
    up = (centre - before > rules.spike) & (centre - after > rules.spike)
    down = (before - centre > rules.spike) & (after - centre > rules.spike)
    calm = np.abs(before - after) < rules.spike / 2
    mask[idx[1:-1][(up | down) & calm]] = True
    return mask


def find_artefacts(values, interval_minutes: float, rules: ArtefactRules = ArtefactRules()):
    """The artefact slots of a gridded series (see the module text for the rules).

    Parameters
    ----------
    values : (n,) float
        Cel on the regular grid, NaN missing.
    interval_minutes : float
        tau.
    rules : ArtefactRules

    Returns
    -------
    mask : (n,) bool
        True where the slot is an artefact.
    artefacts : list of Artefact
        The runs, in grid order.
    """
    values = np.asarray(values, dtype=float)
    observed = values[np.isfinite(values)]
    jumps = np.abs(observed[1:] - observed[:-1])
    if not (observed < rules.floor).any() and not (jumps >= min(rules.min_drop, rules.spike)).any():
        return np.zeros(len(values), dtype=bool), []  # the usual series: nothing near any rule
    spikes = _spikes(values, rules)  # first: the fall back from an upward spike is no detachment
    detached = _detachments(np.where(spikes, np.nan, values), interval_minutes, rules)
    found = sorted(_runs(detached, "detachment") + _runs(spikes, "spike"), key=lambda a: a.first_slot)
    return detached | spikes, found
