"""The linear pre-fit: start values from the data's own physics, no guess needed.

Two regressions that need no simulation, only the logs and the fixed parameters (mass, areas,
volumes, bulk modulus):

* **Friction** (Eq. 1 solved for Eq. 9): on every sample of a free experiment where the piston
  slides (smoothed speed above the rest threshold), the friction force is
  ``F_f = F_act - m a - F_ext`` with ``F_act = p_A A_A - p_B A_B`` (Eq. 3) and ``a`` the
  derivative of the logged velocity (Savitzky-Golay, 15 ms). ``F_f = sigma v + sgn(v) (F_c0 +
  F_s0 exp(-|v|/c_s))`` is linear in ``sigma``, ``F_c0`` and ``F_s0`` for a given ``c_s``:
  non-negative least squares on a grid of ``c_s`` (Huber-reweighted against the transients where
  the smoothing lags) gives all four.
* **Leakage** (Eqs. 4-5 with the valve closed): in every rest with the valve at 0 (a free
  piston held by friction, or a blocked piston), ``V_A/beta dp_A/dt + A_A dx/dt = -C_i (p_A -
  p_B)`` and ``V_B/beta dp_B/dt - A_B dx/dt = C_i (p_A - p_B) - C_e p_B``: the slopes of straight
  lines through the logged pressures give ``C_i`` (and ``C_e``) by weighted least squares.

:func:`identify` starts from these values when the job has no ``[initial]``, or when they give a
lower cost than the job's initial values (then a warning says so).

Examples
--------
A friction law recovered from exact force-balance data:

>>> import numpy as np
>>> v = np.r_[np.linspace(2e-3, 0.1, 200), -np.linspace(2e-3, 0.1, 200)]
>>> F = 2000 * v + np.sign(v) * (400 + 300 * np.exp(-np.abs(v) / 1e-3))
>>> fit = friction_regression(v, F, {}, {"sigma": (0, np.inf), "F_c0": (0, np.inf),
...                           "F_s0": (0, np.inf), "c_s": (1e-4, 0.05)})
>>> [round(fit[n], 3) for n in ("sigma", "F_c0", "F_s0")], round(fit["c_s"] * 1e3, 4)
([2000.0, 400.0, 300.0], 1.0)
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
import types
from collections.abc import Callable, Mapping

import numpy as np

from ..plant import ModelOptions
from ..sim import channel_for
from ._job import IdentificationJob, LogKind
from ._problem import _segments, estimate_noise, position_noise
from ._windows import moving_mean, rest_runs, rest_threshold

__all__ = [
    "BALANCE_RATIO",
    "FRICTION",
    "LEAKAGE",
    "Balance",
    "BalanceCheck",
    "PreFit",
    "STRIBECK_RANGE",
    "balance_checks",
    "friction_law",
    "friction_regression",
    "prefit",
]

#: Parameters the friction regression determines.
FRICTION = ("sigma", "F_c0", "F_s0", "c_s")
#: Parameters the leakage regression determines.
LEAKAGE = ("C_i", "C_e")

_SG_WINDOW = 0.015  # s, Savitzky-Golay window of the velocity derivative
_LEAK_MIN = 0.1  # s, shortest closed-valve rest used for the leakage
_LEAK_SKIP = 0.03  # s, skipped at the start of a rest (spool and pressure transients)
_END_MARGIN = 0.005  # m, samples this close to an end stop are not used


@dataclasses.dataclass(frozen=True)
class PreFit:
    """Result of the pre-fit (SI values).

    Attributes
    ----------
    values
        Parameter -> value for the free parameters the data determined.
    sources
        Parameter -> how it was determined (for the report).
    friction_samples
        Sliding samples used by the friction regression (0: none).
    friction_rms
        RMS of the friction residuals (N) of the regression.
    leakage_rests
        Closed-valve rests used by the leakage regression.
    table
        Binned friction curve ``(v mm/s, data N, pre-fit N, samples)`` for the report.
    friction_data
        The sliding samples of the friction regression and the pre-fit's friction law on them,
        ``(v m/s, F_f N, {sigma, F_c0, F_s0, c_s})`` (``F_f`` the force balance ``F_act - m a -
        F_ext``), for :func:`balance_checks`; ``None`` without them.
    leakage_data
        The leakage regression ``(A, y, w, c)``: rows ``A`` (columns ``C_i``, ``C_e``), targets ``y``,
        weights ``w`` (per unit pressure noise) and the pre-fit's ``(C_i, C_e)``, for
        :func:`balance_checks`; ``None`` without closed-valve rests.
    """

    values: Mapping[str, float]
    sources: Mapping[str, str]
    friction_samples: int = 0
    friction_rms: float = math.nan
    leakage_rests: int = 0
    table: tuple[tuple[float, float, float, int], ...] = ()
    friction_data: tuple[np.ndarray, np.ndarray, Mapping[str, float]] | None = dataclasses.field(
        default=None, compare=False, repr=False
    )
    leakage_data: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = dataclasses.field(
        default=None, compare=False, repr=False
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", types.MappingProxyType(dict(self.values)))
        object.__setattr__(self, "sources", types.MappingProxyType(dict(self.sources)))

    def to_json(self) -> dict:
        """The ``prefit`` entry of ``params.json``."""
        return {
            "values": {k: float(v) for k, v in self.values.items()},
            "sources": dict(self.sources),
            "friction_samples": int(self.friction_samples),
            "friction_rms_N": float(self.friction_rms) if math.isfinite(self.friction_rms) else None,
            "leakage_rests": int(self.leakage_rests),
        }


#: A fitted law whose RMS residual on the pre-fit's balance exceeds this many times the pre-fit's
#: own is reported as contradicting what the logs measure (:class:`BalanceCheck`).
BALANCE_RATIO = 2.0


#: The force balance's samples slower than this many ``c_s`` (the larger of the fit's and the
#: pre-fit's) are the Stribeck range (``exp(-7)``: less than 0.1 % of ``F_s0`` left above it).
STRIBECK_RANGE = 7.0


class Balance(enum.Enum):
    """The balances of the pre-fit that need no valve model."""

    #: friction: ``F_act - m a - F_ext`` on the sliding samples above the Stribeck range (Eq. 1)
    FORCE = "force"
    #: the same on the sliding samples in the Stribeck range (``|v| <=`` :data:`STRIBECK_RANGE` ``c_s``)
    STRIBECK = "stribeck"
    #: leakage: the chamber pressures' drift in closed-valve rests (Eqs. 4-5)
    LEAKAGE = "leakage"

    @property
    def measured(self) -> str:
        """What the logs measure on the balance's samples, as text (ending in its preposition)."""
        return "the pressure drift of" if self is Balance.LEAKAGE else "the force balance F_act - m a - F_ext on"

    @property
    def law(self) -> str:
        """What the fit gives for it, as text."""
        return "leakage" if self is Balance.LEAKAGE else "friction law"

    @property
    def samples(self) -> str:
        """Which samples the balance is made on, as text.

        >>> Balance.STRIBECK.samples
        'sliding samples in the Stribeck range (below 7 c_s)'
        """
        return {
            Balance.FORCE: "sliding samples above the Stribeck range",
            Balance.STRIBECK: f"sliding samples in the Stribeck range (below {STRIBECK_RANGE:g} c_s)",
            Balance.LEAKAGE: "samples in closed-valve rests",
        }[self]


@dataclasses.dataclass(frozen=True)
class BalanceCheck:
    """The fitted parameters on one of the pre-fit's balances, against the pre-fit's own.

    The pre-fit takes friction from the force balance ``F_f = F_act - m a - F_ext`` (measured
    pressures and velocity) and leakage from the pressure drift while the valve is closed: neither
    involves the valve's flows. The simulation fit gets them through the whole model (valve,
    pressures, motion). Where the valve side of the model does not match the rig (a spool overlap
    or edge tolerances the table lacks, hysteresis, a delay, a supply that sags), the simulation
    fit bends friction and leakage to make up for it, and they then miss the balances the logs
    measure by far more than the pre-fit's values do.

    Attributes
    ----------
    balance
        Which balance (:class:`Balance`).
    samples
        Samples of the balance.
    rms_fitted
        RMS residual of the balance with the fitted parameters: N for the force balance, units of
        the stated pressure noise for the leakage balance.
    rms_prefit
        The same with the pre-fit's values (the least-squares fit to the balance).

    Examples
    --------
    >>> c = BalanceCheck(Balance.FORCE, samples=500, rms_fitted=82.0, rms_prefit=10.0)
    >>> round(c.ratio, 1), c.contradicts
    (8.2, True)
    >>> BalanceCheck(Balance.LEAKAGE, samples=880, rms_fitted=40.7, rms_prefit=9.2).contradicts  # no reference
    False
    """

    balance: Balance
    samples: int
    rms_fitted: float
    rms_prefit: float

    @property
    def ratio(self) -> float:
        """``rms_fitted / rms_prefit``."""
        return self.rms_fitted / self.rms_prefit if self.rms_prefit > 0 else math.inf

    @property
    def reference(self) -> bool:
        """Whether the pre-fit's values explain the balance, so that it can judge the fit: always
        for the force balance; for the leakage balance when the rests drift as leakage alone makes
        them, within :data:`BALANCE_RATIO` times the pressure noise (a valve that does not close,
        hysteresis keeping it open, leaves a drift no leakage explains)."""
        return self.balance is not Balance.LEAKAGE or self.rms_prefit <= BALANCE_RATIO

    @property
    def contradicts(self) -> bool:
        """Whether :attr:`ratio` exceeds :data:`BALANCE_RATIO` on a balance that is a :attr:`reference`."""
        return self.reference and self.ratio > BALANCE_RATIO

    @property
    def unit(self) -> str:
        """Unit of the residuals."""
        return "x noise" if self.balance is Balance.LEAKAGE else "N"

    def amount(self, rms: float) -> str:
        """A residual of this balance as text.

        >>> BalanceCheck(Balance.LEAKAGE, 880, 9.3, 0.98).amount(9.3)
        '9.3 times the pressure noise'
        """
        return f"{rms:.3g} times the pressure noise" if self.balance is Balance.LEAKAGE else f"{rms:.3g} N"

    def to_json(self) -> dict:
        """An entry of ``params.json``'s ``prefit.balance_checks``."""
        return {
            "samples": int(self.samples),
            "rms_fitted": float(self.rms_fitted),
            "rms_prefit": float(self.rms_prefit),
            "unit": self.unit,
            "ratio": float(self.ratio) if math.isfinite(self.ratio) else None,
            "reference": bool(self.reference),
            "contradicts": bool(self.contradicts),
        }


def balance_checks(pre: PreFit | None, params: Mapping[str, float]) -> tuple[BalanceCheck, ...]:
    """The balances of ``pre`` with the parameter values ``params`` (SI; friction and leakage
    entries), one :class:`BalanceCheck` per balance the pre-fit had samples for (at least 10).

    Examples
    --------
    >>> v = np.linspace(0.02, 0.2, 50)
    >>> th = {"sigma": 2000.0, "F_c0": 400.0, "F_s0": 300.0, "c_s": 0.001}
    >>> pre = PreFit({}, {}, 50, 1.0, friction_data=(v, friction_law(v, th) + 1.0, th))
    >>> (c,) = balance_checks(pre, {**th, "sigma": 2400.0})
    >>> round(c.rms_fitted, 1), c.contradicts
    (47.9, True)
    """
    out: list[BalanceCheck] = []
    if pre is None:
        return ()
    if pre.friction_data is not None:
        v, F, th_pre = pre.friction_data
        slow = np.abs(v) <= STRIBECK_RANGE * max(float(params["c_s"]), float(th_pre["c_s"]))
        r_fit = F - friction_law(v, params)
        r_pre = F - friction_law(v, th_pre)
        for balance, k in ((Balance.FORCE, ~slow), (Balance.STRIBECK, slow)):
            if k.sum() >= 10:
                rms_fit, rms_pre = (float(np.sqrt(np.mean(r[k] ** 2))) for r in (r_fit, r_pre))
                out.append(BalanceCheck(balance, int(k.sum()), rms_fit, rms_pre))
    if pre.leakage_data is not None:
        A, y, w, c_pre = pre.leakage_data
        c_fit = np.array([params[n] for n in LEAKAGE])
        r_fit = w * (y - A @ c_fit)
        r_pre = w * (y - A @ c_pre)
        out.append(
            BalanceCheck(
                Balance.LEAKAGE, int(y.size), float(np.sqrt(np.mean(r_fit**2))), float(np.sqrt(np.mean(r_pre**2)))
            )
        )
    return tuple(out)


def friction_law(v: np.ndarray, th: Mapping[str, float]) -> np.ndarray:
    """Eq. 9 outside the stick band: ``sigma v + sgn(v) (F_c0 + F_s0 exp(-|v| / c_s))`` (N, SI).

    >>> float(friction_law(np.array([0.1]), {"sigma": 2000.0, "F_c0": 400.0, "F_s0": 300.0, "c_s": 0.001})[0])
    600.0
    """
    s = np.sign(v)
    return th["sigma"] * v + s * (th["F_c0"] + th["F_s0"] * np.exp(-np.abs(v) / th["c_s"]))


def nnls_small(G: np.ndarray, h: np.ndarray, yy: float) -> tuple[np.ndarray, float]:
    """Non-negative least squares from its normal equations: ``min |A c - y|^2, c >= 0`` with
    ``G = A^T A``, ``h = A^T y`` and ``yy = y^T y``, for a few unknowns (every active set is tried).

    Returns the coefficients and the residual sum of squares.

    Examples
    --------
    >>> A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]); y = np.array([1.0, -1.0, 0.5])
    >>> c, ss = nnls_small(A.T @ A, A.T @ y, float(y @ y))
    >>> np.round(c, 6).tolist(), round(ss, 6)
    ([0.75, 0.0], 1.125)
    """
    k = h.size
    try:  # the common case: the unconstrained solution is feasible
        c = np.linalg.solve(G, h)
        if np.all(c >= 0.0):
            return c, max(float(yy - 2.0 * c @ h + c @ G @ c), 0.0)
    except np.linalg.LinAlgError:
        pass
    best_c, best_ss = np.zeros(k), float(yy)
    for mask in range(1, 2**k - 1):
        idx = [j for j in range(k) if mask >> j & 1]
        Gi = G[np.ix_(idx, idx)]
        try:
            ci = np.linalg.solve(Gi, h[idx])
        except np.linalg.LinAlgError:
            continue
        if np.any(ci < 0.0):
            continue
        ss = float(yy - 2.0 * ci @ h[idx] + ci @ Gi @ ci)
        if ss < best_ss:
            best_ss = ss
            best_c = np.zeros(k)
            best_c[idx] = ci
    return best_c, max(best_ss, 0.0)


def friction_regression(
    v: np.ndarray,
    F: np.ndarray,
    fixed: Mapping[str, float],
    bounds: Mapping[str, tuple[float, float]],
) -> dict[str, float]:
    """Fit Eq. 9 to friction forces ``F`` at velocities ``v`` (see the module docstring).

    ``fixed`` holds the values of the friction parameters that are not fitted; ``bounds`` the
    bounds of those that are (every name of :data:`FRICTION` is in one of them). Linear least
    squares with non-negative coefficients for every ``c_s`` of a grid, refined by golden-section
    search between the best point's neighbours, Huber-reweighted four times; numpy only (a few
    milliseconds for 10^4 samples).
    """
    v = np.asarray(v, dtype=float)
    F = np.asarray(F, dtype=float)
    s = np.sign(v)
    av = np.abs(v)
    grid = _cs_grid(v, fixed, bounds)
    w = np.ones_like(v)
    best: dict[str, float] = {}
    names = [n for n in ("sigma", "F_c0", "F_s0") if n not in fixed]

    def solve_at(cs: float) -> tuple[float, dict[str, float]]:
        cols = {"sigma": v, "F_c0": s, "F_s0": s * np.exp(-av / cs)}
        y = F.copy()
        for n, c in cols.items():
            if n in fixed:
                y -= fixed[n] * c
        if not names:
            return float(np.sum(w * y * y)), {"c_s": float(cs)}
        A = np.column_stack([cols[n] for n in names])
        Aw = A * w[:, None]
        coef, _ = nnls_small(A.T @ Aw, Aw.T @ y, float(y @ (w * y)))
        r = y - A @ coef  # from the residuals: the normal equations' sum cancels digits
        return float(r @ (w * r)), {**dict(zip(names, (float(c) for c in coef), strict=True)), "c_s": float(cs)}

    for _ in range(4):  # Huber reweighting
        ss = [solve_at(cs)[0] for cs in grid]
        i = int(np.argmin(ss))
        if 0 < i < grid.size - 1:  # refine between the neighbours of the best grid point
            q = _golden(lambda q: solve_at(math.exp(q))[0], math.log(grid[i - 1]), math.log(grid[i + 1]))
            best = solve_at(math.exp(q))[1]
        else:
            best = solve_at(grid[i])[1]
        th = {**fixed, **best}
        r = F - friction_law(v, th)
        scale = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-12
        k = 1.345 * scale
        w = np.where(np.abs(r) <= k, 1.0, k / np.maximum(np.abs(r), 1e-300))
    out = {n: best[n] for n in best if n not in fixed}
    for n in list(out):
        if n in bounds:
            lo, hi = bounds[n]
            out[n] = float(min(max(out[n], lo), hi))
    return out


def _golden(f: Callable[[float], float], a: float, b: float, tol: float = 1e-8) -> float:
    """Minimiser of a unimodal ``f`` on ``[a, b]`` by golden-section search (to ``tol``)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def _cs_grid(v: np.ndarray, fixed: Mapping[str, float], bounds: Mapping[str, tuple[float, float]]) -> np.ndarray:
    """Grid of ``c_s`` values: within its bounds, from a third of the slowest sliding speed."""
    if "c_s" in fixed:
        return np.array([fixed["c_s"]])
    lo, hi = bounds["c_s"]
    lo = max(lo, 1e-5, float(np.min(np.abs(v))) / 3.0 if v.size else 1e-5)
    hi = min(hi, 0.1) if math.isfinite(hi) else 0.1
    return np.geomspace(lo, max(hi, lo * 1.0001), 49)


def savgol(y: np.ndarray, fs: float, deriv: int = 0, window: float = _SG_WINDOW) -> np.ndarray:
    """Savitzky-Golay filter of order 2 over ``window`` seconds (value or first derivative).

    Interior samples by convolution with the least-squares coefficients; the first and last half
    windows from a quadratic fitted to the first and last window (as scipy's ``mode="interp"``).

    Examples
    --------
    >>> t = np.arange(200) / 1000.0
    >>> bool(np.allclose(savgol(3 * t**2 - t, 1000.0, deriv=1), 6 * t - 1))
    True
    """
    y = np.asarray(y, dtype=float)
    n = max(5, int(round(window * fs)) | 1)
    n = min(n, y.size - (1 - y.size % 2))
    if n < 5:
        return np.gradient(y) * fs if deriv else y.copy()
    h = n // 2
    k = np.arange(-h, h + 1, dtype=float)
    P = np.linalg.pinv(np.vander(k, 3, increasing=True))  # rows: value, slope, curvature / 2
    row = P[deriv] * (fs if deriv else 1.0)
    out = np.empty_like(y)
    out[h : y.size - h] = np.correlate(y, row, mode="valid")
    for sl, kk in ((slice(0, n), np.arange(n, dtype=float) - h), (slice(y.size - n, y.size), k)):
        c = P @ y[sl]  # quadratic around the window's centre
        val = c[0] + c[1] * kk + c[2] * kk * kk if not deriv else (c[1] + 2.0 * c[2] * kk) * fs
        if sl.start == 0:
            out[:h] = val[:h]
        else:
            out[y.size - h :] = val[n - h :]
    return out


def _separable(v: np.ndarray, F: np.ndarray) -> bool:
    """Whether ``F = sigma v + F_c0 sgn(v)`` determines both to 10 % (relative standard errors of
    the least-squares fit on the sliding samples).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> v = np.r_[np.full(200, 0.02), np.full(200, -0.06)] + rng.normal(0, 1e-4, 400)
    >>> F = 2000 * v + 400 * np.sign(v) + rng.normal(0, 5, 400)
    >>> _separable(v, F), _separable(v[:200], F[:200])  # two speeds, one speed
    (True, False)
    """
    A = np.column_stack([v, np.sign(v)])
    coef, *_ = np.linalg.lstsq(A, F, rcond=None)
    r = F - A @ coef
    s2 = float(r @ r) / max(F.size - 2, 1)
    try:
        cov = s2 * np.linalg.inv(A.T @ A)
    except np.linalg.LinAlgError:
        return False
    rel = np.sqrt(np.maximum(np.diag(cov), 0.0)) / np.maximum(np.abs(coef), 1e-300)
    return bool(np.all(rel < 0.1))


def static_force(th: Mapping[str, float]) -> float:
    """The largest force the model's friction holds at rest: Eq. 9 at the stick band's edge,
    ``sigma v_stick + F_c0 + F_s0 exp(-v_stick / c_s)`` (:class:`pgnn_casadi.plant.ModelOptions`).

    Examples
    --------
    >>> round(static_force({"sigma": 2000.0, "F_c0": 400.0, "F_s0": 300.0, "c_s": 1e-3}), 3)
    671.651
    """
    vs = ModelOptions().v_stick
    return th["sigma"] * vs + th["F_c0"] + th["F_s0"] * math.exp(-vs / th["c_s"])


def _f_s0_for(need: float, th: Mapping[str, float]) -> float:
    """``F_s0`` that makes :func:`static_force` equal ``need`` at the other values of ``th``."""
    vs = ModelOptions().v_stick
    return max(need - th["F_c0"] - th["sigma"] * vs, 0.0) * math.exp(vs / th["c_s"])


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral of ``y`` over ``t`` from ``t[0]``."""
    return np.r_[0.0, np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))]


def prefit(job: IdentificationJob) -> PreFit | None:
    """Pre-fit of the job's free friction and leakage parameters (``None`` if the logs allow none)."""
    ps = job.params
    free = set(job.free)
    base = dict(job.initial)

    def value(n: str) -> float:
        return float(base[n]) if n in base else float(getattr(ps, n))

    m, AA, AB = value("m"), value("A_A"), value("A_B")
    beta, VA0, VB0 = value("beta"), value("V_A0"), value("V_B0")
    half = 0.5 * ps.stroke
    values: dict[str, float] = {}
    sources: dict[str, str] = {}

    # -------------------------------------------------------------- friction
    fr_free = [n for n in FRICTION if n in free]
    vs, Fs = [], []
    hold: list[float] = []  # largest force friction held in each rest
    onset: list[float] = []  # force at which the piston broke away after each rest
    n_exp = 0
    if fr_free:
        for e in job.experiments:
            log = e.log
            if e.kind is not LogKind.FREE or not all(channel_for(c).column in log for c in ("v", "pA", "pB")):
                continue
            fs = e.fs
            v = log.si("v")
            if v.size < 20:
                continue
            nv = e.noise.get("v_mm_s", estimate_noise(v))
            F_act = log.si("pA") * AA - log.si("pB") * AB
            if "F_ext" in e.inputs:
                F_ext = np.full(v.size, e.inputs["F_ext"])
            elif channel_for("F_ext").column in log:
                F_ext = log.si("F_ext")
            else:
                F_ext = np.zeros(v.size)
            vsm = savgol(v, fs)
            a = savgol(v, fs, deriv=1)
            Fn = savgol(F_act - F_ext, fs)
            Ff = Fn - m * a
            thr = rest_threshold(fs, nv)
            m_sm = max(1, int(round(0.02 * fs)))
            still = np.abs(moving_mean(v, m_sm)) < thr
            for ra, rb in rest_runs(still, max(2, int(round(0.05 * fs)))):
                hold.append(float(np.max(np.abs(Fn[ra:rb]))))
                # break-away: the peak friction (force balance) while the piston gathers speed
                w_end = min(v.size, rb + max(2, int(round(0.03 * fs))))
                slow = np.abs(vsm[rb:w_end]) < max(10.0 * thr, 5e-3)
                if rb < v.size and slow.any():
                    onset.append(float(np.max(np.abs(Ff[rb:w_end][slow]))))
            if channel_for("x").column in log:
                # the still phases before the fit's slides from rest, up to the logged departure:
                # friction held the force there
                Fm = moving_mean(F_act - F_ext, max(1, int(round(0.005 * fs))))
                slow_v = max(1e-3, 5.0 * nv)
                ws = _segments(e, nv, position_noise(log.si("x")))
                for w0, w1 in itertools.pairwise(ws):
                    if w0.still and not w1.slow and w1.from_rest:
                        moving = np.nonzero(np.abs(v[w1.start : w1.stop]) >= slow_v)[0]
                        dep = w1.start + (int(moving[0]) if moving.size else 0)
                        if dep - w0.start >= max(5, int(round(0.01 * fs))):
                            hold.append(float(np.max(np.abs(Fm[w0.start : dep]))))
            sel = np.abs(vsm) > thr
            if channel_for("x").column in log:
                sel &= np.abs(log.si("x")) < half - _END_MARGIN
            if sel.sum() < 10:
                continue
            n_exp += 1
            vs.append(vsm[sel])
            Fs.append(Ff[sel])
    fr_samples = 0
    fr_rms = math.nan
    table: list[tuple[float, float, float, int]] = []
    separable = True
    if vs and sum(x.size for x in vs) >= 50 and {"sigma", "F_c0"} <= set(fr_free):
        # sigma v and F_c0 sgn(v) are told apart only by different speeds: with (nearly) one
        # speed the regression trades one for the other (relative standard error above 10 %)
        separable = _separable(np.concatenate(vs), np.concatenate(Fs))
        if not separable:
            for n in ("sigma", "F_c0"):
                sources[n] = (
                    "not determined: the sliding samples do not separate sigma from F_c0 (too few different speeds)"
                )
    if vs and sum(x.size for x in vs) >= 50 and separable:
        v_all = np.concatenate(vs)
        F_all = np.concatenate(Fs)
        fixed = {n: value(n) for n in FRICTION if n not in free}
        bnds = {n: job.bounds[n] for n in fr_free}
        est = friction_regression(v_all, F_all, fixed, bnds)
        grid = _cs_grid(v_all, fixed, bnds)
        undetermined: list[str] = []
        breakaway = False
        if "c_s" in est and (est["c_s"] <= grid[0] * 1.0001 or est["c_s"] >= grid[-1] / 1.0001):
            # the Stribeck pair runs to the edge of its grid: the sliding samples do not determine
            # it. Keep the initial F_s0, c_s and fit sigma, F_c0 where the Stribeck term has decayed
            undetermined = [n for n in ("F_s0", "c_s") if n in free]
            fixed.update({n: value(n) for n in ("F_s0", "c_s")})
            fast = np.abs(v_all) > 5.0 * fixed["c_s"]
            if fast.sum() >= 50:
                v_all, F_all = v_all[fast], F_all[fast]
            est = friction_regression(v_all, F_all, fixed, {n: bnds[n] for n in bnds if n not in fixed})
        th = {**fixed, **est}
        # the rests bound the break-away force from below: friction held |F_act| there. A
        # Stribeck pair below that bound lets the model's piston slip through every rest, where
        # the cost is rough and its Jacobian meaningless; take the break-away force from the
        # onsets of motion instead and fit c_s for it
        if hold and {"F_s0", "c_s"} <= free | set(fixed):
            need = 1.02 * max(hold)
            if onset:
                need = max(need, float(np.median(onset)))
            if "F_s0" in free and static_force(th) < need:
                # the model holds up to its static force at the stick band's edge; raise F_s0 to
                # the break-away force and refit c_s for it (three times: the static force depends
                # on c_s); sigma and F_c0 stay those of the sliding samples
                f2 = {**fixed, "sigma": th["sigma"], "F_c0": th["F_c0"], "F_s0": th["F_s0"]}
                b2 = {n: bnds[n] for n in bnds if n not in f2}
                est2: dict[str, float] = {}
                c_s = th["c_s"]
                for _ in range(3):
                    f2["F_s0"] = _f_s0_for(need, {**th, "c_s": c_s})
                    est2 = friction_regression(v_all, F_all, f2, b2) if b2 else {}
                    g2 = _cs_grid(v_all, f2, b2)
                    if "c_s" in est2 and (est2["c_s"] <= g2[0] * 1.0001 or est2["c_s"] >= g2[-1] / 1.0001):
                        f2["c_s"] = value("c_s")
                        c_s = f2["c_s"]
                        f2["F_s0"] = _f_s0_for(need, {**th, **est2, "c_s": c_s})
                        est2 = friction_regression(v_all, F_all, f2, {n: b2[n] for n in b2 if n != "c_s"})
                        undetermined = [n for n in ("c_s",) if n in free]
                        break
                    undetermined = []
                    c_s = est2.get("c_s", c_s)
                est = {**{n: th[n] for n in ("sigma", "F_c0") if n in est}, **est2, "F_s0": f2["F_s0"]}
                if "c_s" not in est2 and "c_s" in free and "c_s" not in undetermined:
                    est["c_s"] = f2.get("c_s", c_s)
                th = {**f2, **est}
                breakaway = True
        r = F_all - friction_law(v_all, th)
        fr_samples = int(v_all.size)
        fr_rms = float(np.sqrt(np.mean(r * r)))
        for n in fr_free:
            if n in undetermined:
                sources[n] = "not determined by the sliding samples (the Stribeck fit ran to the edge of its c_s grid)"
                continue
            values[n] = est[n]
            if n == "F_s0" and breakaway:
                sources[n] = (
                    f"break-away: the model's static force F_c0 + F_s0 exp(-v_stick/c_s) = {static_force(th):.4g} N, "
                    f"the force at which the piston started after its rests (at least 1.02 x the largest force "
                    f"friction held, {max(hold):.4g} N)"
                )
                continue
            sources[n] = f"force balance F_act - m a - F_ext on {fr_samples} sliding samples of {n_exp} experiment(s)"
        edges = (
            np.unique(
                np.r_[
                    -np.geomspace(0.5, max(1.0, 1e3 * np.abs(v_all).max()), 8)[::-1],
                    np.geomspace(0.5, max(1.0, 1e3 * np.abs(v_all).max()), 8),
                ]
            )
            * 1e-3
        )
        for lo, hi in itertools.pairwise(edges):
            k = (v_all >= lo) & (v_all < hi)
            if k.sum() >= 5:
                vm = float(np.mean(v_all[k]))
                table.append(
                    (vm * 1e3, float(np.median(F_all[k])), float(friction_law(np.array([vm]), th)[0]), int(k.sum()))
                )

    # -------------------------------------------------------------- leakage
    lk_free = [n for n in LEAKAGE if n in free]
    rows: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    ws: list[np.ndarray] = []
    n_rest = 0
    if lk_free:
        for e in job.experiments:
            log = e.log
            if not all(channel_for(c).column in log for c in ("pA", "pB")) or "u_pct" not in log:
                continue
            fs = e.fs
            u = log.si("u")
            closed = np.abs(u) <= 1e-9
            if e.kind is LogKind.FREE:
                if "v_mm_s" not in log or "x_mm" not in log:
                    continue
                v = log.si("v")
                nv = e.noise.get("v_mm_s", estimate_noise(v))
                m_sm = max(1, int(round(0.02 * fs)))
                closed &= np.abs(moving_mean(v, m_sm)) < rest_threshold(fs, nv)
                x = log.si("x")
            elif e.kind is LogKind.PRESCRIBED_MOTION:
                if e.inputs.get("v", None) != 0.0:
                    continue  # only a clamped piston
                x = np.full(u.size, e.inputs["x"]) if "x" in e.inputs else log.si("x")
            else:
                continue
            sp = [
                e.noise.get(c, estimate_noise(log[c])) * (1e5 if c not in e.noise else 1.0)
                for c in ("pA_bar", "pB_bar")
            ]
            pA, pB = log.si("pA"), log.si("pB")
            t = log.t
            skip = int(round(_LEAK_SKIP * fs))
            for a, b in rest_runs(closed, int(round(_LEAK_MIN * fs)) + skip):
                a += skip
                tt = t[a:b]
                xm = float(np.mean(x[a:b]))
                VA = VA0 + AA * xm
                VB = VB0 - AB * xm
                dx = x[a:b] - x[a] if e.kind is LogKind.FREE else np.zeros(b - a)
                I_dp = _cumtrapz(pA[a:b] - pB[a:b], tt)
                I_pB = _cumtrapz(pB[a:b], tt)
                n_rest += 1
                # integral form (exact also when the pressures relax within the rest), offsets removed
                # chamber A: VA/beta (pA - pA0) + AA (x - x0) = -C_i int(pA - pB)
                yA = VA / beta * pA[a:b] + AA * dx
                # chamber B: VB/beta (pB - pB0) - AB (x - x0) = C_i int(pA - pB) - C_e int(pB)
                yB = VB / beta * pB[a:b] - AB * dx
                for yv, c1, c2, wv in (
                    (yA, -I_dp, np.zeros_like(I_dp), (VA / beta * sp[0]) ** -2),
                    (yB, I_dp, -I_pB, (VB / beta * sp[1]) ** -2),
                ):
                    rows.append(np.column_stack([c1 - c1.mean(), c2 - c2.mean()]))
                    ys.append(yv - yv.mean())
                    ws.append(np.full(yv.size, wv))
    leak_data = None
    if rows:
        A = np.vstack(rows)
        y = np.concatenate(ys)
        w = np.sqrt(np.concatenate(ws))
        y_all = y.copy()
        names = []
        cols = []
        for j, n in enumerate(LEAKAGE):
            if n in free:
                names.append(n)
                cols.append(A[:, j])
            else:
                y = y - value(n) * A[:, j]
        M = np.column_stack(cols)
        Mw = M * w[:, None]
        if np.linalg.matrix_rank(Mw) == len(names):
            norm = np.linalg.norm(Mw, axis=0)
            Ms, yw = Mw / norm, y * w
            coef = nnls_small(Ms.T @ Ms, Ms.T @ yw, float(yw @ yw))[0] / norm
            for n, c in zip(names, coef, strict=True):
                lo, hi = job.bounds[n]
                values[n] = float(min(max(c, lo), hi))
                sources[n] = f"pressure drift through the leakage in {n_rest} closed-valve rest(s)"
            c_pre = np.array([values.get(n, value(n)) for n in LEAKAGE])
            leak_data = (A, y_all, w, c_pre)
    if not values:
        return None
    data = (v_all.copy(), F_all.copy(), dict(th)) if fr_samples else None
    return PreFit(values, sources, fr_samples, fr_rms, n_rest, tuple(table), data, leak_data)
