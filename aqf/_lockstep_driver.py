"""Many subjects' fits in lockstep: their filter passes gathered into shared calls.

:func:`run_in_lockstep` runs each call (for :func:`aqf.identify_many`: ``aqf.identify`` of
one subject of a chunk) in a greenlet of its own. The fit is the unchanged code of
:func:`aqf.identify` (the search, the local optimizer, the covariance, the scale
fallback); only where its :class:`aqf.objective.Objective` needs a pass does it switch back
to the driver with the request (the objective finds the driver on the greenlet it was
made in). When every subject waits on a request or has finished, the driver serves the
requests together and resumes each subject with its own answer:

* the compiled value-only lanes of :meth:`Objective.values_only` (the start search) of all
  subjects whose series have the same length, objective and rows of W*: one
  :func:`aqf._lockstep.lockstep_values` call, so the lanes of different subjects fill the
  vector blocks together. A lane's value does not depend on the other lanes of the call
  (:mod:`aqf._lockstep`), so each subject gets the values its own call gives, bit for bit;
* the full passes (:meth:`Objective.evaluate` not memoised) of all subjects with the same
  series shape, method and parameters: one :func:`aqf.objective.evaluate_many` call,
  which counts, memoises and calls back for each objective as its own ``evaluate`` does.

So a subject's result equals ``aqf.identify`` of that subject alone bit for bit
(tests/test_lockstep_fits.py), and does not depend on which subjects share its chunk. A
pass that raises raises in its own subject's greenlet (:func:`evaluate_many` says how);
a failing batched lanes call lets every subject of it make its own call. A shared
callback sees each subject's passes in that subject's order, the subjects interleaved.
The other passes stay in the subject's greenlet: :meth:`Objective.value_only` (the
bracketing scale fallback; its numpy sums agree with the lockstep lanes only to 1e-12),
the likelihood gradients of the MLE covariance and the innovation variances.

Why greenlets and not generators: a generator can only suspend in its own frame, so every
function between the objective and the fit (the search, four optimizers, the covariance,
the scale fallback, scipy's L-BFGS-B and Brent loops calling back into Python) would have
to become a generator, a second copy of Algorithm 3. A greenlet suspends the whole stack
of the fit, scipy's frames included, so the fit stays the one code of ``aqf.identify``;
a switch there and back costs 0.7 us (docs/performance.md), against ~0.1 ms for a pass.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Callable, NamedTuple, Sequence

import greenlet
import numpy as np

from ._lockstep import lockstep_values
from .objective import Evaluation, Objective, evaluate_many

__all__ = ["outcome", "run_in_lockstep"]


class _FullPass(NamedTuple):
    """A subject waits for ``objective.evaluate(u)``."""

    objective: Objective
    u: np.ndarray

    def group(self) -> tuple:
        """What full passes share in one :func:`evaluate_many` call: the series' shape, the
        rows of W*, the number of parameters, the method and its options (what a compiled
        multi-lane pass needs to be alike)."""
        obj = self.objective
        model = obj.problem.model
        return obj.problem.z.shape, obj.problem.structure.rows, len(self.u), obj.method, obj.burn_in, model.noise_parameter


class _Lanes(NamedTuple):
    """A subject waits for ``lockstep_values(systems, z_lanes, rows, **options)``."""

    systems: list
    z_lanes: np.ndarray
    rows: tuple
    options: dict

    def group(self) -> tuple:
        """What lanes must share to run in one call: the sizes, the series length, the rows
        of W* and the objective's options."""
        S = self.systems[0]
        return (S.n, S.m, S.q), self.z_lanes.shape[1:], self.rows, tuple(sorted(self.options.items()))


class _Driver:
    """What an objective made in a subject's greenlet hands its passes to."""

    def __init__(self):
        self.greenlet = greenlet.getcurrent()

    def full_pass(self, objective: Objective, u: np.ndarray) -> Evaluation | None:
        """``objective.evaluate(u)`` as the driver makes it; None: make it yourself (the driver
        itself is asking, from :func:`evaluate_many`)."""
        if greenlet.getcurrent() is self.greenlet:
            return None
        return self.greenlet.switch(_FullPass(objective, u))

    def values(self, systems, z_lanes, rows, **options):
        """``lockstep_values`` of these lanes with other subjects' lanes; None: make the call yourself."""
        if greenlet.getcurrent() is self.greenlet:
            return None
        return self.greenlet.switch(_Lanes(list(systems), z_lanes, rows, options))


def outcome(call: Callable[[], Any]) -> Callable[[], tuple[str, Any]]:
    """The call made to return ``("ok", value)`` or ``("error", exception)`` instead of raising."""

    def run():
        try:
            return "ok", call()
        except Exception as exc:  # noqa: BLE001 - returned in order, as the one-by-one loop does
            return "error", exc

    return run


class _Chunk:
    """The subjects of one :func:`run_in_lockstep` call, their outcomes and their open requests."""

    def __init__(self, calls: Sequence[Callable[[], Any]]):
        driver = _Driver()
        self.subjects = []
        for call in calls:
            g = greenlet.greenlet(outcome(call))
            g.lockstep_driver = driver
            self.subjects.append(g)
        self.outcomes: list[tuple[str, Any] | None] = [None] * len(calls)
        self.requests: dict[int, _FullPass | _Lanes] = {}

    def resume(self, i: int, answer=None, *, throw: BaseException | None = None) -> None:
        """Run subject i until its next request (kept for the next round) or its end."""
        g = self.subjects[i]
        self._advance(i, g.throw(throw) if throw is not None else g.switch(answer))

    def _advance(self, i: int, out) -> None:
        if self.subjects[i].dead:
            self.outcomes[i] = out
        else:
            self.requests[i] = out

    def run(self) -> list[tuple[str, Any]]:
        for i in range(len(self.subjects)):
            self._advance(i, self.subjects[i].switch())
        while self.requests:
            batch, self.requests = self.requests, {}
            for members in _groups(batch, _Lanes):
                self._serve_lanes([batch[i] for i in members], members)
            for members in _groups(batch, _FullPass):
                self._serve_full_passes([batch[i] for i in members], members)
        return self.outcomes

    def _serve_lanes(self, requests: list[_Lanes], members: list[int]) -> None:
        """One lockstep_values call for the lanes of one group, each subject resumed with its own."""
        first = requests[0]
        try:
            values, W = lockstep_values(
                [S for r in requests for S in r.systems], np.concatenate([r.z_lanes for r in requests]),
                first.rows, **first.options,
            )  # fmt: skip
        except Exception:  # noqa: BLE001 - each subject makes its own call and meets its own error
            for i in members:
                self.resume(i, None)
            return
        start = 0
        for i, r in zip(members, requests):
            end = start + len(r.systems)
            self.resume(i, (values[start:end].copy(), W[start:end].copy()))
            start = end

    def _serve_full_passes(self, requests: list[_FullPass], members: list[int]) -> None:
        """One :func:`evaluate_many` for the full passes of one group; when it raises, the
        exception goes to the subject it belongs to (the last one whose pass was counted)
        and the rest are served again."""
        while members:
            objectives = [r.objective for r in requests]
            U = [r.u for r in requests]
            counts = [obj.n_evaluations for obj in objectives]
            try:
                evaluations = evaluate_many(objectives, U)
            except Exception as exc:  # noqa: BLE001 - handed to the subject whose pass raised
                counted = [k for k, obj in enumerate(objectives) if obj.n_evaluations != counts[k]]
                if not counted:  # raised before any pass: each subject makes its own
                    for i in members:
                        self.resume(i, None)
                    return
                failed = counted[-1]
                for i, obj, u in zip(members[:failed], objectives, U):
                    self.resume(i, obj.evaluate(u))  # memoised by evaluate_many: no pass, no count
                self.resume(members[failed], throw=exc)
                requests, members = requests[failed + 1 :], members[failed + 1 :]
                continue
            for i, evaluation in zip(members, evaluations):
                self.resume(i, evaluation)
            return


def _groups(batch: dict[int, Any], kind: type) -> list[list[int]]:
    """The subjects waiting on a request of this kind, by the request's group, in order."""
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, request in batch.items():
        if isinstance(request, kind):
            groups[request.group()].append(i)
    return list(groups.values())


def run_in_lockstep(calls: Sequence[Callable[[], Any]]) -> list[tuple[str, Any]]:
    """Run the calls (each a whole fit, e.g. ``aqf.identify`` of one subject) in lockstep.

    Returns, in the order of ``calls``, ``("ok", value)`` or ``("error", exception)`` for
    each: what the call returns or raises when run alone.
    """
    return _Chunk(calls).run()
