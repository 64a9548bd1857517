"""Regression data for the recurrent feedforwards (Eq. 50) and the benchmark NN, with the split.

The split is **chronological**: the first 70 % of the regressor rows (in time order) train, the last
30 % validate. This is what Keras' ``validation_split`` (the paper's TensorFlow) does, and it is the
honest choice for time series: neighbouring samples at 250 Hz are nearly identical, so a shuffled
split would put near-copies of every validation sample into the training set and report an
optimistic error. Mini-batches are shuffled *within* the training part.

Rows are built per segment with :func:`pgnn_casadi.reduce.regressor_matrix`, so no regressor
straddles the gap between two kept strokes.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from ..errors import ConfigurationError, LogFormatError
from ..plant import ParameterSet
from ..reduce import regressor_matrix
from ..sim import Trajectory
from ._certificate import admissible_pL
from ._datasets import BenchmarkTable, PressureSignal, load_pressure

__all__ = [
    "SplitMode",
    "RegressionData",
    "recurrent_data",
    "regression_rows",
    "BenchmarkData",
    "benchmark_data",
]


class SplitMode(enum.Enum):
    """How rows are divided into training and validation parts."""

    CHRONOLOGICAL = "chronological"
    SHUFFLED = "shuffled"


@dataclasses.dataclass(frozen=True, eq=False)
class RegressionData:
    """Rows ``phi[k] = [pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]`` (Pa, %) and targets ``u[k]`` (%).

    Attributes
    ----------
    phi
        ``(N, 6)`` regressor rows.
    target
        ``(N,)`` valve openings ``u[k]``.
    segment
        ``(N,)`` segment id of each row (rows never span two segments).
    time
        ``(N,)`` time of sample ``k``.
    train, val
        Index arrays of the two parts.
    pL_range
        ``(lo, hi)`` (Pa) the recurrent models admit for every ``pL`` input (the plant's range,
        :func:`~pgnn_casadi.learn.admissible_pL`); ``None``: the range of the rows.
    """

    phi: np.ndarray
    target: np.ndarray
    segment: np.ndarray
    time: np.ndarray
    train: np.ndarray
    val: np.ndarray
    pL_range: tuple[float, float] | None = None

    @property
    def n(self) -> int:
        """Number of rows."""
        return int(self.target.size)


def regression_rows(pL: np.ndarray, u: np.ndarray, t: np.ndarray) -> RegressionData:
    """Rows of one contiguous series, all in ``train`` (see :func:`~pgnn_casadi.reduce.regressor_matrix`).

    Examples
    --------
    >>> d = regression_rows(np.arange(8.0), np.arange(8.0) * 10, np.arange(8.0))
    >>> d.phi[0].tolist(), float(d.target[0]), float(d.time[0])
    ([3.0, 2.0, 1.0, 0.0, 10.0, 1.0], 20.0, 2.0)
    """
    r = regressor_matrix(pL, u)
    return RegressionData(
        np.asarray(r.phi),
        np.asarray(r.target),
        np.zeros(len(r)),
        np.asarray(t, dtype=float)[r.k],
        np.arange(len(r)),
        np.arange(0),
    )


def recurrent_data(
    tr: Trajectory,
    params: ParameterSet,
    *,
    signal: PressureSignal = PressureSignal.FORCE_EQUIVALENT,
    train_fraction: float = 0.7,
    split: SplitMode = SplitMode.CHRONOLOGICAL,
    seed: int = 0,
    Ts: float | None = None,
) -> RegressionData:
    """Regressor rows of a PGNN data set (segments from the ``segment`` column, or one segment).

    ``Ts`` (s), when given, must be the sample period of every segment: the regressor's
    ``pL[k+1] .. pL[k-2]`` are one sample apart and the physics layer is discretised at ``Ts``.

    Raises
    ------
    LogFormatError
        If the log lacks ``u_pct`` or the pressure/force columns the chosen signal needs, or the
        sample period is not uniform within a segment or differs from ``Ts``.
    """
    if not 0 < train_fraction < 1:
        raise ConfigurationError(f"train_fraction must be in (0, 1), got {train_fraction}")
    need = ["u_pct"] + (["F_N"] if signal is PressureSignal.FORCE_EQUIVALENT and "F_N" in tr else ["pA_bar", "pB_bar"])
    missing = [c for c in need if c not in tr]
    if missing:
        raise LogFormatError(f"PGNN data set: missing column(s) {', '.join(missing)}")
    pL = load_pressure(tr, params, signal)
    seg = tr["segment"] if "segment" in tr else np.zeros(len(tr))
    phis, targets, segs, times = [], [], [], []
    for s in np.unique(seg[seg >= 0]):
        m = np.nonzero(seg == s)[0]
        if m.size < 5:
            continue
        dt = np.diff(tr.t[m])
        if np.ptp(dt) > 1e-6 * np.median(dt):
            j = int(np.argmax(np.abs(dt - np.median(dt))))
            raise LogFormatError(
                f"PGNN data set: segment {s:g} is not uniformly sampled: the step from t = "
                f"{tr.t[m][j]:.6g} s to {tr.t[m][j + 1]:.6g} s is {dt[j]:.6g} s where the others are "
                f"{np.median(dt):.6g} s; resample the log, or number the gap-free runs in a 'segment' "
                f"column (rows with segment < 0 are ignored)"
            )
        if Ts is not None and abs(dt.mean() - Ts) > 1e-6 * Ts:
            raise LogFormatError(
                f"PGNN data set: segment {s:g} is sampled every {dt.mean() * 1e3:.6g} ms but the models "
                f"run at Ts = {Ts * 1e3:.6g} ms; give --Ts {dt.mean():.6g} (s) or resample the log to Ts"
                + (
                    " (a step of a second or more: is the t_s column in ms? t_s is in seconds)"
                    if dt.mean() >= 0.5
                    else ""
                )
            )
        r = regressor_matrix(pL[m], tr["u_pct"][m])
        phis.append(r.phi)
        targets.append(r.target)
        segs.append(np.full(len(r), s))
        times.append(tr.t[m][r.k])
    if not phis:
        raise LogFormatError("PGNN data set: no segment with at least 5 samples")
    phi, target = np.vstack(phis), np.concatenate(targets)
    segment, time = np.concatenate(segs), np.concatenate(times)
    order = np.argsort(time, kind="stable")
    phi, target, segment, time = phi[order], target[order], segment[order], time[order]
    n = target.size
    n_train = int(round(train_fraction * n))
    if split is SplitMode.CHRONOLOGICAL:
        idx = np.arange(n)
    else:
        idx = np.random.default_rng(seed).permutation(n)
    return RegressionData(
        phi, target, segment, time, np.sort(idx[:n_train]), np.sort(idx[n_train:]), pL_range=admissible_pL(params)
    )


@dataclasses.dataclass(frozen=True, eq=False)
class BenchmarkData:
    """Inputs ``[v (m/s), F (N)]`` and steady openings (%) of the benchmark grid.

    Split at random into training, validation (early stopping) and test points, 70/15/15 by
    default as MATLAB's ``trainlm`` workflow does (grid points are not a time series).
    """

    X: np.ndarray
    y: np.ndarray
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def benchmark_data(
    table: BenchmarkTable, *, fractions: tuple[float, float] = (0.7, 0.15), seed: int = 0
) -> BenchmarkData:
    """Valid grid points, split at random into train / validation / test."""
    ok = table.valid()
    X = np.column_stack([table.v[ok], table.F[ok]])
    y = table.u[ok]
    if y.size < 6:
        raise LogFormatError(
            f"benchmark table: {y.size} valid grid points (rows with a finite u_pct); "
            f"give at least 6, over at least 2 speeds and 2 forces"
        )
    for i, col in enumerate(("v_mm_s", "F_N")):
        if np.unique(X[:, i]).size < 2:
            raise LogFormatError(
                f"benchmark table: every valid row has the same {col}; the network maps "
                f"speed and force to the opening, so give at least 2 values of each"
            )
    f_train, f_val = fractions
    if not (0 < f_train < 1 and 0 <= f_val < 1 - f_train):
        raise ConfigurationError(f"fractions must satisfy 0 < train < 1, 0 <= val < 1 - train: {fractions}")
    idx = np.random.default_rng(seed).permutation(y.size)
    n_train = int(round(f_train * y.size))
    n_val = int(round(f_val * y.size))
    return BenchmarkData(
        X, y, np.sort(idx[:n_train]), np.sort(idx[n_train : n_train + n_val]), np.sort(idx[n_train + n_val :])
    )
