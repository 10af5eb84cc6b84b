"""Small vectorised numerical helpers for the planning core (numpy only).

The docking solve (SPEC 2.5) needs extrema and first crossings of smooth
one-dimensional functions, exact well below a millimetre and in a fraction of
a millisecond, for a whole batch of candidates at once. Successive grid
zooming does that without derivatives: each round samples the current bracket
and shrinks it around the best sample by a factor of (points - 1) / 2.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

ArrayFn = Callable[[np.ndarray], np.ndarray]


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def unit_vector(angle_rad: np.ndarray | float) -> np.ndarray:
    """(cos a, sin a) stacked on a last axis of length 2."""
    return np.stack([np.cos(angle_rad), np.sin(angle_rad)], axis=-1)


def zoom_extremum(
    f: ArrayFn,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    maximise: bool,
    points: int = 17,
    rounds: int = 4,
    first_points: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Argument and value of the extremum of ``f`` on [lo, hi], per batch element.

    ``lo`` and ``hi`` have the batch shape; ``f`` is called with an array of
    shape ``batch + (n,)`` and returns values of that shape. ``f`` must not
    return NaN (use +-inf for "infeasible"): this runs on the per-solve hot
    path, where a NaN filter per round would cost more than the rest.
    The first round may use more points (``first_points``) to find the right
    basin of a multimodal function; later rounds refine it. The bracket after
    the last round, hence the precision of the argument, is
    2 (hi - lo) / (first_points - 1) * (2 / (points - 1)) ** (rounds - 1).

    When the best sample sits on a bound of the domain in two rounds running,
    the search stops there: the extremum is that bound, and further rounds,
    which assume (as every round does) one extremum per bracket, could only
    pick it again.
    """
    lo = domain_lo = np.asarray(lo, dtype=float)
    hi = domain_hi = np.asarray(hi, dtype=float)
    pick = np.argmax if maximise else np.argmin
    n = first_points or points
    if lo.ndim == 0:
        return _zoom_scalar(f, float(lo), float(hi), pick, n, points, rounds)
    pinned_before = False
    for _ in range(rounds):
        s = np.arange(n) / (n - 1)
        width = hi - lo
        y = f(lo[..., None] + width[..., None] * s)
        k = pick(y, axis=-1)
        x_best = lo + width * s[k]
        pinned = bool(np.all((x_best == domain_lo) | (x_best == domain_hi)))
        if pinned and pinned_before:
            break
        pinned_before = pinned
        step = width / (n - 1)
        lo, hi = np.maximum(lo, x_best - step), np.minimum(hi, x_best + step)
        n = points
    y_best = np.max(y, axis=-1) if maximise else np.min(y, axis=-1)
    return x_best, y_best


def _zoom_scalar(f: ArrayFn, lo: float, hi: float, pick, n: int, points: int, rounds: int):
    """:func:`zoom_extremum` for one bracket, with its bookkeeping in Python floats (0-d numpy is
    slow)."""
    domain_lo, domain_hi = lo, hi
    pinned_before = False
    for _ in range(rounds):
        s = _FRACTIONS.get(n)
        if s is None:
            s = np.arange(n) / (n - 1)
        width = hi - lo
        y = f(lo + width * s)
        k = int(pick(y))
        x_best, y_best = lo + width * float(s[k]), y[k]
        pinned = x_best in (domain_lo, domain_hi)
        if pinned and pinned_before:
            break
        pinned_before = pinned
        step = width / (n - 1)
        lo, hi = max(lo, x_best - step), min(hi, x_best + step)
        n = points
    return np.asarray(x_best), np.asarray(y_best)


# The sample fractions of the usual grid sizes, made once (read-only constants, not state).
_FRACTIONS = {n: np.arange(n) / (n - 1) for n in (9, 17, 33, 91, 121, 181)}
for _fractions in _FRACTIONS.values():
    _fractions.flags.writeable = False


def zoom_first_crossing(
    f: ArrayFn,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    points: int = 17,
    rounds: int = 5,
    first_points: int | None = None,
) -> np.ndarray:
    """Smallest x in [lo, hi] with f(x) <= 0, per batch element; NaN where there is none.

    ``f`` is called like in :func:`zoom_extremum`. Each round keeps the
    bracket between the last sample above zero and the first at or below it,
    shrinking it by (points - 1). A crossing narrower than the first round's
    step can be missed: choose ``first_points`` for the feature size. Where
    f(lo) <= 0 already, the answer is lo. Without any crossing in the first
    round there is nothing to refine, and the search ends there.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    n = first_points or points
    found = None
    for _ in range(rounds):
        s = np.arange(n) / (n - 1)
        width = hi - lo
        below = f(lo[..., None] + width[..., None] * s) <= 0.0
        if found is None:
            found = below.any(axis=-1)
            if not found.any():
                break
        k = np.argmax(below, axis=-1)
        first = lo + width * s[k]
        lo, hi = np.where(k > 0, first - width / (n - 1), first), first
        n = points
    return np.where(found, hi, np.nan)
