"""Rests and slides in a log: where the piston stands or creeps and where it slides.

A free experiment is cut into *windows* (:func:`pgnn_casadi.identify._problem.prepare`): the
fitted model simulates the free cylinder only while the logged piston *slides* (:func:`slides`:
faster than :data:`SLIDE_SPEED`, from its departure at rest to the moment it has slowed down
again). Everything slow in between -- rests, leakage-driven creep, stick-slip, the spool opening
before the departure, the last millimetres per second of a stop -- is simulated with the logged
motion (a prescribed motion: friction plays no part, the pressures follow the valve, the leakage
and the logged volume changes). Each slide starts from the logged position at rest with its
chamber pressures estimated.

Why: where the piston is slow, Eq. 9's Stribeck branch has a negative slope (the linearisation
grows at ``(F_s0/c_s - sigma)/m``, about 10^4 /s), so a simulated piston stick-slips or creeps
at the wrong moments, every slip multiplies the sensitivities, the cost turns rough (it jumps
when a slip moves by one RK4 step) and its Jacobian overflows. A slide passes that region once,
at its departure, within a millisecond.

Examples
--------
>>> import numpy as np
>>> v = np.r_[np.zeros(300), np.full(300, 0.05), np.zeros(400)]
>>> rest_mask(v, 1000.0, 2e-4)[[0, 450, 999]].tolist()
[True, False, True]
>>> rest_runs(rest_mask(v, 1000.0, 2e-4), 50)
[(0, 276), (625, 1000)]
>>> [tuple(w[:3]) for w in slides(v, 1000.0, 2e-4)]
[(0, 295, True), (295, 602, False), (602, 1000, True)]
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SLIDE_SPEED", "Window", "crept", "moving_mean", "rest_mask", "rest_runs", "rest_threshold", "slides"]

#: Length (s) of the centred moving average that decides "at rest" (long enough to ride out the
#: brief stick-slip spikes of a creeping piston).
_SMOOTH = 0.05


def moving_mean(y: np.ndarray, m: int) -> np.ndarray:
    """Centred moving average over ``m`` samples (shorter at the ends)."""
    y = np.asarray(y, dtype=float)
    m = max(1, min(int(m), y.size))
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(y.size)
    lo = np.clip(i - m // 2, 0, y.size)
    hi = np.clip(i - m // 2 + m, 0, y.size)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def rest_threshold(fs: float, noise_v: float) -> float:
    """Smoothed speed (m/s) below which the piston counts as standing: 5 noise levels of the
    moving average, at least 1 mm/s (ten times the model's stick band: a piston held by friction
    may still creep while leakage flows into a small chamber)."""
    m = max(1, int(round(_SMOOTH * fs)))
    return max(5.0 * noise_v / np.sqrt(m), 1e-3)


def rest_mask(v: np.ndarray, fs: float, noise_v: float) -> np.ndarray:
    """Samples where the (smoothed) logged speed is below :func:`rest_threshold`."""
    m = max(1, int(round(_SMOOTH * fs)))
    return np.abs(moving_mean(v, m)) < rest_threshold(fs, noise_v)


def rest_runs(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the runs of ``True`` at least ``min_len`` samples long."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    d = np.diff(np.r_[0, m.astype(np.int8), 0])
    starts = np.nonzero(d == 1)[0]
    stops = np.nonzero(d == -1)[0]
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= min_len]


#: Speed (m/s) above which the piston slides clear of the Stribeck region: five times the paper's
#: ``c_s`` (1 mm/s), where ``exp(-|v|/c_s)`` has decayed below 1 %.
SLIDE_SPEED = 5e-3
#: Moving average (s) of the slide test (short: a slide is told from a stop within milliseconds).
_SLIDE_SMOOTH = 0.005
#: Shortest slide (s) simulated as a free motion, and shortest slow phase that separates two.
_MIN_SLIDE = 0.01
#: How far back (s) before a slide its departure (the slowest sample) is searched.
_LEAD = 0.03


class Window(NamedTuple):
    """A window of a log (sample range ``start:stop``), see :func:`slides`.

    ``slow``: simulated with the logged motion; ``still``: a slow window in which the piston stands
    still (prescribed as standing); ``from_rest``: a slide that starts from a piston at rest.
    """

    start: int
    stop: int
    slow: bool
    from_rest: bool = True
    still: bool = False


def slides(v: np.ndarray, fs: float, noise_v: float, x: np.ndarray | None = None, noise_x: float = 0.0) -> list[Window]:
    """:class:`Window` s covering a logged velocity ``v`` (m/s) at ``fs`` Hz.

    A slide is a run of at least 10 ms where the 5 ms moving average of ``|v|`` exceeds
    :data:`SLIDE_SPEED` (or 5 of its noise levels); slides less than 10 ms apart are one (a
    reversal). A slide ends where the piston has slowed below the threshold again; the windows
    between slides are slow (``slow = True``). A slide *from rest* (``from_rest = True``) starts
    at its departure, found by going back from the slide while the smoothed speed keeps falling
    (at most 30 ms); the slow window before it is split where the piston came to stand still
    (position within three noise levels of the departure's, speed below rest): that *still*
    window (``still = True``) is prescribed as standing. When the logged position ``x`` (m, noise
    or resolution ``noise_x``) shows that the piston crept in the 50 ms before the departure, or
    the logged speed falls back to rest (5 noise levels, at least 1 mm/s) within 30 ms after it
    first exceeded the threshold, the break-away is a stick-slip sequence (a creeping piston sits
    on the Stribeck branch), whose slips no simulation follows; the slide then starts where the
    logged piston keeps sliding for 5 ms (``from_rest = False``: its velocity is estimated there),
    and a burst that does not slide steadily for 10 ms is part of the slow phase.
    A log without a slide is one window ``(0, n, False, True)``: it is simulated as it is.
    """
    v = np.asarray(v, dtype=float)
    n = v.size
    m = max(1, int(round(_SLIDE_SMOOTH * fs)))
    vs = np.abs(moving_mean(v, m))
    thr = max(SLIDE_SPEED, 5.0 * noise_v / np.sqrt(m))
    gap = max(2, int(round(_MIN_SLIDE * fs)))
    slow = max(1e-3, 5.0 * noise_v)  # a logged speed below this is a piston at rest
    runs = rest_runs(vs > thr, 1)
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and a - merged[-1][1] < gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    merged = [r for r in merged if r[1] - r[0] >= gap]
    if not merged:
        return [Window(0, n, False, True)]
    out: list[Window] = []
    pos = 0
    lead = max(1, int(round(_LEAD * fs)))
    before = max(2, int(round(_CREEP * fs)))
    for a, b in merged:
        lo = max(pos, a - lead)
        start = a
        while start > lo and vs[start - 1] < vs[start]:  # back down the acceleration to the rest
            start -= 1
        k1 = a
        while k1 < b - 1 and abs(v[k1]) <= thr:
            k1 += 1
        # a departure that sticks again (the logged speed falls back to rest after it slid)
        restick = bool(np.any(np.abs(v[k1 : min(b, k1 + lead)]) < slow))
        if start > 0 and (restick or (x is not None and crept(x, start, before, noise_x))):
            # stick-slip: start where the logged piston itself keeps sliding for 5 ms
            start = k1
            while start < b - m and np.any(np.abs(v[start : start + m]) <= thr):
                start += 1
            if b - start < gap:
                continue  # it never slides steadily: a stick-slip burst, part of the slow phase
        from_rest = start < a or start == 0
        if from_rest:
            # the departure: two samples before the last logged speed at rest (the smoothing and
            # the noise blur it; the model holds the piston until its own break-away anyway)
            while start > pos and abs(v[start]) >= slow:
                start -= 1
            start = max(pos, start - 2)
        still = start
        if from_rest and x is not None:
            # the still phase before the departure: the position stays within three noise levels
            xm = moving_mean(x, 5)
            tol = 3.0 * max(noise_x, 1e-9)
            while still > pos and abs(xm[still - 1] - xm[start]) <= tol and vs[still - 1] < slow:
                still -= 1
        if still - pos < 2:  # no room for a slow window before it
            still = pos
        if start - still < 2:
            start = still
        if still > pos:
            out.append(Window(pos, still, True, True, False))
        if start > still:
            out.append(Window(still, start, True, True, True))
        out.append(Window(start, b, False, from_rest))
        pos = b
    if pos < n:
        if n - pos < 2:
            out[-1] = out[-1]._replace(stop=n)
        else:
            out.append(Window(pos, n, True, True))
    return out


#: Time (s) before a departure in which the position is checked for creep.
_CREEP = 0.05


def crept(x: np.ndarray, k: int, before: int, noise_x: float) -> bool:
    """Whether the position ``x`` moved in the ``before`` samples up to sample ``k`` by more than
    three times its noise or resolution ``noise_x`` (means of 5 samples at both ends).

    Examples
    --------
    >>> x = np.r_[np.zeros(100), np.linspace(0.0, 5e-5, 60)]
    >>> crept(x, 100, 50, 1e-6), crept(x, 159, 50, 1e-6)
    (False, True)
    """
    x = np.asarray(x, dtype=float)
    a = max(0, k - before)
    if k - a < 10:
        return False
    return bool(abs(np.mean(x[k - 5 : k + 1]) - np.mean(x[a : a + 5])) > 3.0 * noise_x)
