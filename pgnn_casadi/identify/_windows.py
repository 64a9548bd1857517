"""Rests in a log: where the piston stands still, for the fit's windows and the pre-fit.

A free experiment whose piston stops and starts again (stop-and-go, a sequence of steps in one
log) is cut into *windows* at its rests: each window after the first starts at a logged rest,
from the logged position with ``v = 0`` (the piston stands) and with its chamber pressures
estimated. Inside a rest the model's stick band holds the piston, so a wrong friction guess
cannot make the simulated piston slide for seconds and carry that error through the rest of the
log; and a window is short, so the sensitivities through the Stribeck branch (whose negative
slope at low speed makes the linearised dynamics unstable while the piston breaks away) stay
finite.

Examples
--------
>>> import numpy as np
>>> v = np.r_[np.zeros(300), np.full(300, 0.05), np.zeros(400)]
>>> u = np.r_[np.zeros(300), np.full(300, 10.0), np.zeros(400)]
>>> rest_mask(v, 1000.0, 2e-4)[[0, 450, 999]].tolist()
[True, False, True]
>>> window_starts(v, u, 1000.0, 2e-4)
(0, 620)
"""

from __future__ import annotations

import numpy as np

__all__ = ["moving_mean", "rest_mask", "rest_runs", "window_starts"]

#: Length (s) of the centred moving average that decides "at rest" (long enough to ride out the
#: brief stick-slip spikes of a creeping piston).
_SMOOTH = 0.05
#: Shortest rest (s) at which a window may start.
_MIN_REST = 0.05
#: Shortest window (s).
_MIN_WINDOW = 0.2
#: Time (s) the valve command must have been constant before a cut (the spool has settled).
_SETTLE = 0.03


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


def window_starts(v: np.ndarray, u: np.ndarray, fs: float, noise_v: float) -> tuple[int, ...]:
    """Sample indices where windows start: 0, then the start of every rest after a motion.

    A cut is placed in a rest of at least 50 ms that follows a motion (smoothed speed above
    four times the rest threshold, at least 2 mm/s), once the valve command has been constant
    for 30 ms; every window is at least 0.2 s long.
    """
    v = np.asarray(v, dtype=float)
    u = np.asarray(u, dtype=float)
    n = v.size
    m = max(1, int(round(_SMOOTH * fs)))
    sm = np.abs(moving_mean(v, m))
    thr = rest_threshold(fs, noise_v)
    moving = sm > max(4.0 * thr, 2e-3)
    settle = max(1, int(round(_SETTLE * fs)))
    min_rest = max(2, int(round(_MIN_REST * fs)))
    min_win = max(2, int(round(_MIN_WINDOW * fs)))
    changed = np.r_[True, np.diff(u) != 0]
    last_change = np.maximum.accumulate(np.where(changed, np.arange(n), 0))
    starts = [0]
    for a, b in rest_runs(sm < thr, min_rest):
        if not moving[starts[-1] : a].any():
            continue  # no motion since the last cut
        cut = a
        while cut < b - min_rest // 2 and cut - last_change[cut] < settle:
            cut += 1
        if cut >= b - min_rest // 2 or cut - starts[-1] < min_win or n - cut < min_win:
            continue
        starts.append(int(cut))
    return tuple(starts)
