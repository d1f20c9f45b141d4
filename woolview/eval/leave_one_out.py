"""Choosing a setting with one fleece left out, and what that choice scores held out.

A setting tuned on every fleece it is then scored on looks better than it is. Here
each fleece in turn is held out: among the candidate methods (one setting each), the
one whose pooled moved-marker figure over the *other* fleeces is lowest is chosen, and
the held-out fleece's markers are scored with that choice. Pooling the held-out
fleeces' markers gives figures that no fleece's own markers helped to choose.
:func:`leave_one_fleece_out` does this over per-marker errors, e.g. from the
``markers.csv`` of a ``woolview eval`` run (``benchmarks/lofo_choice.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["CRITERIA", "LeaveOneOut", "by_fleece", "leave_one_fleece_out", "pooled_figures"]

CRITERIA = ("p90", "median", "mean")
"""Pooled moved-marker figures a choice can minimise (ties go to the next, in order)."""


def pooled_figures(errors: np.ndarray) -> dict[str, float]:
    """Median, mean and 90th percentile of the finite ``errors`` (NaN without any)."""
    e = np.asarray(errors, np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"median": float("nan"), "mean": float("nan"), "p90": float("nan"), "n": 0}
    return {"median": float(np.median(e)), "mean": float(e.mean()),
            "p90": float(np.percentile(e, 90)), "n": int(e.size)}


@dataclass(frozen=True)
class LeaveOneOut:
    """What :func:`leave_one_fleece_out` found.

    Attributes
    ----------
    chosen : dict
        Fleece -> the candidate chosen without it.
    held_out : dict
        :func:`pooled_figures` of the held-out fleeces' errors, each scored with the
        candidate chosen without it.
    candidates : dict
        Candidate -> :func:`pooled_figures` over every fleece (for comparison, not a
        held-out figure).
    """

    chosen: dict[str, str]
    held_out: dict[str, float]
    candidates: dict[str, dict[str, float]]


def leave_one_fleece_out(errors: Mapping[str, Mapping[str, np.ndarray]],
                         criterion: str = "p90") -> LeaveOneOut:
    """Choose a candidate per held-out fleece on the other fleeces, and score it held out.

    Parameters
    ----------
    errors : mapping
        ``errors[candidate][fleece]``: the errors of that candidate's moved markers on
        that fleece, px (NaN: unscored). Every candidate must have every fleece, and
        there must be two fleeces or more.
    criterion : {"p90", "median", "mean"}
        The pooled figure over the other fleeces that the choice minimises; ties are
        broken by the other figures in :data:`CRITERIA` order, then by the candidates'
        order.

    Returns
    -------
    LeaveOneOut

    Raises
    ------
    ValueError
        An unknown criterion, no candidates, fewer than two fleeces, or a candidate
        without some fleece.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    names = list(errors)
    if not names:
        raise ValueError("no candidates to choose from")
    fleeces = sorted(errors[names[0]])
    if len(fleeces) < 2:
        raise ValueError("leaving one fleece out needs two fleeces or more")
    for name in names:
        if sorted(errors[name]) != fleeces:
            raise ValueError(f"candidate {name!r} has fleeces {sorted(errors[name])}, "
                             f"not {fleeces}")
    order = (criterion, *(c for c in CRITERIA if c != criterion))
    chosen: dict[str, str] = {}
    held: list[np.ndarray] = []
    for out in fleeces:
        def key(k: int) -> tuple[float, ...]:
            rest = np.concatenate([np.asarray(errors[names[k]][f], np.float64)
                                   for f in fleeces if f != out])
            figures = pooled_figures(rest)
            return (*(np.inf if np.isnan(figures[c]) else figures[c] for c in order), k)

        best = names[min(range(len(names)), key=key)]
        chosen[out] = best
        held.append(np.asarray(errors[best][out], np.float64))
    every = {name: pooled_figures(np.concatenate([np.asarray(errors[name][f], np.float64)
                                                  for f in fleeces])) for name in names}
    return LeaveOneOut(chosen, pooled_figures(np.concatenate(held)), every)


def by_fleece(pairs: Sequence[str], values: Sequence[float]) -> dict[str, np.ndarray]:
    """Group per-marker ``values`` by the fleece of their ``pairs`` (``"fleece00/01"``)."""
    out: dict[str, list[float]] = {}
    for pair, v in zip(pairs, values):
        out.setdefault(str(pair).split("/")[0], []).append(float(v))
    return {k: np.asarray(v, np.float64) for k, v in out.items()}
