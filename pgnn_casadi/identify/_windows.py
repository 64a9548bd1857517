"""Rests in a log: where the piston stands still, for the fit's windows and the pre-fit.

A free experiment whose piston stands still at times (a rest before a step, stop-and-go) is cut
into *windows* at its rests (:func:`pgnn_casadi.identify._problem.prepare`): a rest is simulated
with the logged motion (the piston stands or creeps; friction plays no part, the pressures drift
through the leakage) and each motion starts from the logged position at rest with its chamber
pressures estimated. A wrong friction guess then cannot make the simulated piston stick-slip
through a rest -- where the Stribeck branch's negative slope makes every slip multiply the
sensitivities, so the cost turns rough and its Jacobian overflows.

Examples
--------
>>> import numpy as np
>>> v = np.r_[np.zeros(300), np.full(300, 0.05), np.zeros(400)]
>>> rest_mask(v, 1000.0, 2e-4)[[0, 450, 999]].tolist()
[True, False, True]
>>> rest_runs(rest_mask(v, 1000.0, 2e-4), 50)
[(0, 276), (625, 1000)]
"""

from __future__ import annotations

import numpy as np

__all__ = ["moving_mean", "rest_mask", "rest_runs", "rest_threshold"]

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
