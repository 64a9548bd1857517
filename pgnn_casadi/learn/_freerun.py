"""Free run: a recurrent feedforward fed its own previous output, as it runs on the PLC.

Table 6 ranks the models by their one-step error: each row gets the *logged* ``u[k-1]``, so a model
that repeats it (persistence) already scores well, and the score says little about the feedforward
in closed loop, where the model's own ``u[k-1]`` is fed back. :func:`free_run` predicts a run of
rows recursively from the logged value at its first row; :func:`prediction_scores` gives both
errors and the skill against the matching naive forecast (one step: ``u[k] = u[k-1]``; free run:
the opening held at the run's first value).

Examples
--------
>>> import numpy as np
>>> from pgnn_casadi.feedforward import FeedforwardSpec
>>> from pgnn_casadi.learn import regression_rows
>>> d = regression_rows(np.zeros(10), np.full(10, 5.0), np.arange(10.0))
>>> spec = FeedforwardSpec.physical(np.array([0, 0, 0, 0, 1.0, 0.0]), Ts=0.004)  # u[k] = u[k-1]
>>> free_run(spec, d, d.train).tolist()[:3]
[5.0, 5.0, 5.0]
"""

from __future__ import annotations

import math

import numpy as np

from ..feedforward import FeedforwardSpec
from ._data import RegressionData

__all__ = ["free_run", "prediction_scores", "runs"]


def runs(data: RegressionData, idx: np.ndarray) -> list[np.ndarray]:
    """``idx`` cut into runs of consecutive rows of one segment (where a free run restarts)."""
    idx = np.asarray(idx)
    if idx.size == 0:
        return []
    breaks = np.nonzero((np.diff(idx) != 1) | (np.diff(data.segment[idx]) != 0))[0] + 1
    return np.split(idx, breaks)


def free_run(spec: FeedforwardSpec, data: RegressionData, idx: np.ndarray) -> np.ndarray:
    """Predictions of ``u[k]`` for the rows ``idx``, each run started from its first row's logged ``u[k-1]``.

    The output is clipped to ``[spec.u_min, spec.u_max]`` and fed back, as the block and the closed
    loop do. All runs advance together (one vectorised evaluation per step).
    """
    idx = np.asarray(idx)
    chains = runs(data, idx)
    if not chains:
        return np.empty(0)
    length = max(len(c) for c in chains)
    grid = np.full((len(chains), length), -1)
    for j, c in enumerate(chains):
        grid[j, : len(c)] = c
    u = np.array([data.phi[c[0], 4] for c in chains], dtype=float)
    pred = np.empty(grid.shape)
    for k in range(length):
        live = grid[:, k] >= 0
        X = data.phi[grid[live, k], :5].copy()
        X[:, 4] = u[live]
        y = np.clip(np.atleast_1d(spec.evaluate(X)), spec.u_min, spec.u_max)
        u[live] = y
        pred[live, k] = y
    rows, vals = grid[grid >= 0], pred[grid >= 0]
    sorter = np.argsort(idx, kind="stable")
    out = np.empty(len(idx))
    out[sorter[np.searchsorted(idx, rows, sorter=sorter)]] = vals
    return out


def prediction_scores(spec: FeedforwardSpec, data: RegressionData, idx: np.ndarray | None = None) -> dict[str, float]:
    """One-step and free-run MSE (%^2) on ``idx`` (default: the validation rows) and the skills.

    ``skill_one_step = 1 - one_step_mse / persistence_mse`` (persistence: ``u[k] = u[k-1]``);
    ``skill_free_run = 1 - free_run_mse / hold_mse`` (hold: each run's first logged opening held).
    A skill of 0 is the naive forecast's, 1 a perfect prediction, negative worse than naive.
    """
    idx = data.val if idx is None else np.asarray(idx)
    if idx.size == 0:
        nan = math.nan
        keys = ("one_step_mse", "free_run_mse", "persistence_mse", "hold_mse", "skill_one_step", "skill_free_run")
        return dict.fromkeys(keys, nan)
    y = data.target[idx]
    one = float(np.mean((spec.evaluate(data.phi[idx, :5]) - y) ** 2))
    free = float(np.mean((free_run(spec, data, idx) - y) ** 2))
    pers = float(np.mean((data.phi[idx, 4] - y) ** 2))
    hold = np.concatenate([np.full(len(c), data.phi[c[0], 4]) for c in runs(data, idx)])
    hold_mse = float(np.mean((hold - y) ** 2))
    return {
        "one_step_mse": one,
        "free_run_mse": free,
        "persistence_mse": pers,
        "hold_mse": hold_mse,
        "skill_one_step": 1.0 - one / pers if pers > 0 else math.nan,
        "skill_free_run": 1.0 - free / hold_mse if hold_mse > 0 else math.nan,
    }
