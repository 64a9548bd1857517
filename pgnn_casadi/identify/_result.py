"""The result of an identification: estimates, Gauss-Newton covariance, warnings, fit quality.

Uncertainty: with ``J`` the Jacobian of the residuals weighted by the channel noise levels, the
covariance of the (scaled) unknowns is ``s * (J^T J)^-1`` -- restricted to the null space of
the continuity constraints for multiple shooting, and with the estimated initial states as
nuisance unknowns, so their uncertainty widens the parameters' intervals. ``s`` is the a-posteriori
variance factor ``|r|^2 / (N - n)`` when it exceeds 1 (residuals larger than the stated noise:
model mismatch or optimistic noise levels) and 1 otherwise (the intervals never become narrower
than the stated noise levels imply, even for noiseless synthetic data). The 95 % interval is
``estimate +- t_0.975(N - n) * std_error``.

Examples
--------
>>> round(nrmse_fit([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), 6)
100.0
>>> round(nrmse_fit([1.0, 2.0, 3.0], [2.0, 2.0, 2.0]), 6)
0.0
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
from collections.abc import Mapping, Sequence

import numpy as np

from ..plant import ParameterSet
from ..sim import channel_for
from ._job import IdentificationJob, LogKind, Shooting, model_parameter_units
from ._prefit import BALANCE_RATIO, FRICTION, BalanceCheck, friction_law
from ._solver import Iteration

__all__ = [
    "EXPERIMENT_ADVICE",
    "ExperimentFit",
    "FitResult",
    "bandwidth",
    "covariance",
    "identifiability_warnings",
    "nrmse_fit",
    "report_markdown",
    "robust_covariance",
    "updated_parameters",
]

#: Which experiment identifies each parameter (used in the identifiability warnings).
EXPERIMENT_ADVICE: dict[str, str] = {
    "sigma": "valve steps of several amplitudes (different steady velocities; the viscous "
    "coefficient is the slope of friction force over velocity)",
    "F_c0": "valve steps in both directions at several amplitudes (the Coulomb force is the "
    "friction offset at zero velocity)",
    "F_s0": "slow-speed ramps of the valve opening through break-away (|v| below a few c_s) or "
    "break-away tests from rest; above about 5 c_s the Stribeck term has vanished, so step "
    "responses barely see it",
    "c_s": "slow-speed ramps of the valve opening through break-away (|v| below a few c_s) or "
    "break-away tests from rest; above about 5 c_s the Stribeck term has vanished, so step "
    "responses barely see it",
    "C_i": 'a blocked-piston pressure test (kind = "prescribed_motion", inputs = { v = "0 m/s" }):'
    " pressurise one chamber with a small opening, close the valve and let the pressures "
    "relax through C_i",
    "C_e": "a blocked-piston test with chamber B pressurised and the valve closed (chamber B drains through C_e only)",
    "beta": "fast pressure transients at a blocked piston (valve steps; dp/dt = beta/V times the valve flow)",
    "m": "large, fast valve steps with velocity logged at a high rate (the acceleration phase)",
    "tau_ext": "process logs that push through the yield force with a rising force (kind = "
    '"process"), with the pushing or external force logged',
    "F_yield": 'process logs that push through the yield force (kind = "process"), with the '
    "pushing or external force logged",
    "valve_gain": "steps at several openings with the velocity logged (steady velocity = valve flow / piston area)",
}
_MEASURE = (
    "measure it directly (datasheet or geometry): step responses see it only in combination with other parameters"
)


def nrmse_fit(measured: Sequence[float] | np.ndarray, simulated: Sequence[float] | np.ndarray) -> float:
    """Fit in percent as MATLAB's ``compare`` defines it: ``100 (1 - |y - y_sim| / |y - mean(y)|)``.

    100 % is a perfect fit, 0 % is no better than the mean, negative is worse than the mean.
    """
    y = np.asarray(measured, dtype=float)
    ys = np.asarray(simulated, dtype=float)
    den = float(np.linalg.norm(y - y.mean()))
    num = float(np.linalg.norm(y - ys))
    if den == 0.0:
        return 100.0 if num == 0.0 else -math.inf
    return 100.0 * (1.0 - num / den)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _fm(d: Mapping) -> Mapping:
    return types.MappingProxyType(dict(d))


@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentFit:
    """Measured and simulated channels of one experiment at the estimates (log units).

    Attributes
    ----------
    name, kind, source
        LoggedExperiment name, :class:`LogKind` and log path.
    t
        Sample times (s).
    u
        Valve opening command (%).
    channels
        Fitted log columns.
    measured, simulated
        ``len(channels) x n`` arrays in log units (read-only).
    noise
        Noise level per channel in log units, and whether it was given (``True``) or estimated.
    fit_percent
        NRMSE fit per channel (%).
    x0
        Initial state (SI) used for the simulation, by state name.
    shooting, intervals
        :class:`Shooting` and number of shooting intervals (of the first window).
    windows
        Number of windows the log was cut into at its rests (1: not cut).
    """

    name: str
    kind: LogKind
    source: str
    t: np.ndarray
    u: np.ndarray
    channels: tuple[str, ...]
    measured: np.ndarray
    simulated: np.ndarray
    noise: Mapping[str, tuple[float, bool]]
    fit_percent: Mapping[str, float]
    x0: Mapping[str, float]
    shooting: Shooting
    intervals: int
    windows: int = 1

    def __post_init__(self) -> None:
        for f in ("t", "u", "measured", "simulated"):
            object.__setattr__(self, f, _ro(getattr(self, f)))
        for f in ("noise", "fit_percent", "x0"):
            object.__setattr__(self, f, _fm(getattr(self, f)))


@dataclasses.dataclass(frozen=True, eq=False)
class FitResult:
    """Everything an identification produced (SI values; see :meth:`to_json` for the file form).

    Attributes
    ----------
    names
        Free parameters, in the job's order.
    estimates, initial, std_error
        Name -> SI value (``std_error`` is ``inf`` for a parameter the data cannot determine).
        ``std_error`` is the larger of ``std_error_gn`` and ``std_error_robust``.
    std_error_gn
        Gauss-Newton standard error (white noise at the stated levels, widened by the variance
        factor when it exceeds 1).
    std_error_robust
        Sandwich standard error, robust to correlated residuals from model mismatch: the larger of
        the Newey-West estimate (correlations over a few samples) and the window-clustered one
        (:func:`cluster_covariance`: residuals correlated over whole windows).
    bounds, ci95
        Name -> ``(lower, upper)`` (SI). ``ci95`` is ``ci95_noise`` widened on each side by
        ``|valve_table_shift|``.
    ci95_noise
        The 95 % interval of the noise alone: ``estimate +- t * std_error``.
    valve_table_shift
        Name -> how far the estimate moves when the valve table is interpolated the other way
        (:attr:`FitOptions.table_check`; empty without a table or the check).
    correlation
        Correlation matrix of the estimates (order of ``names``; NaN where undefined).
    cost
        Final cost ``1/2 sum r^2`` of the noise-weighted residuals.
    variance_factor
        ``sum r^2 / (N - n)``: about 1 when the model explains the data down to the noise.
    n_residuals, dof
        Number of residuals ``N`` and degrees of freedom ``N - n``.
    converged, iterations, message, seconds
        Solver outcome and wall time.
    warnings
        Human-readable warnings (identifiability, bounds, convergence, model mismatch).
    fit_percent
        LoggedExperiment -> channel -> NRMSE fit (%).
    experiments
        :class:`ExperimentFit` per experiment.
    params
        The complete updated parameter set.
    history
        Solver iterations.
    job_source
        Path of the job file.
    poorly_identifiable
        Free parameters named in an identifiability warning (CI wider than the estimate,
        undetermined, or ``|correlation| > 0.95`` with another one).
    prefit
        The linear pre-fit (:class:`~pgnn_casadi.identify.PreFit`), or ``None``.
    balance_checks
        The fitted friction and leakage on the pre-fit's balances, which need no valve model
        (:class:`~pgnn_casadi.identify.BalanceCheck`, one per balance with a free parameter); where
        one :attr:`~pgnn_casadi.identify.BalanceCheck.contradicts` the fit, a warning says so.
    start
        Where the fit started: ``"initial values"`` or ``"pre-fit"``.
    start_costs
        Cost at each candidate start.

    ``std_error`` and ``ci95`` are NaN ("unknown") when the Jacobian at the end is no basis for
    them (not converged, or singular at a kink where the cost does rise): a warning says why.
    """

    names: tuple[str, ...]
    estimates: Mapping[str, float]
    initial: Mapping[str, float]
    std_error: Mapping[str, float]
    std_error_gn: Mapping[str, float]
    std_error_robust: Mapping[str, float]
    bounds: Mapping[str, tuple[float, float]]
    ci95: Mapping[str, tuple[float, float]]
    correlation: np.ndarray
    cost: float
    variance_factor: float
    n_residuals: int
    dof: int
    converged: bool
    iterations: int
    message: str
    seconds: float
    warnings: tuple[str, ...]
    fit_percent: Mapping[str, Mapping[str, float]]
    experiments: tuple[ExperimentFit, ...]
    params: ParameterSet
    history: tuple[Iteration, ...] = ()
    job_source: str = ""
    poorly_identifiable: tuple[str, ...] = ()
    prefit: object | None = None
    balance_checks: tuple[BalanceCheck, ...] = ()
    start: str = "initial values"
    start_costs: Mapping[str, float] = dataclasses.field(default_factory=dict)
    ci95_noise: Mapping[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    valve_table_shift: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_costs", _fm(self.start_costs))
        if not self.ci95_noise:
            object.__setattr__(self, "ci95_noise", self.ci95)
        for f in (
            "estimates",
            "initial",
            "std_error",
            "std_error_gn",
            "std_error_robust",
            "bounds",
            "ci95",
            "ci95_noise",
            "valve_table_shift",
        ):
            object.__setattr__(self, f, _fm(getattr(self, f)))
        object.__setattr__(self, "fit_percent", _fm({k: _fm(v) for k, v in self.fit_percent.items()}))
        object.__setattr__(self, "correlation", _ro(self.correlation))

    def identifiable(self, name: str) -> bool:
        """False when ``name`` is named in an identifiability warning.

        Examples
        --------
        >>> r = dataclasses.replace(_EXAMPLE, poorly_identifiable=("c_s",))
        >>> r.identifiable("c_s"), r.identifiable("sigma")
        (False, True)
        """
        return name not in self.poorly_identifiable

    def to_json(self) -> dict:
        """The ``params.json`` document (non-finite numbers become ``null``).

        Keys: ``estimates``, ``units``, ``std_error``, ``ci95``, ``correlation`` (``names``,
        ``matrix``), ``fit_percent``, ``cost``, ``variance_factor`` (``2 cost / (N - n)``: about 1 when
        the residuals match the stated noise), ``converged``, ``iterations``, ``seconds``,
        ``warnings``, ``intervals_known`` (false when the intervals are unknown: then
        ``std_error`` and ``ci95`` are ``null``), ``start`` and ``prefit``; ``ci95_noise`` (the
        noise part of ``ci95``) and ``valve_table_shift`` (``null`` without the table check).
        """
        units = model_parameter_units()
        return {
            "estimates": {n: _num(self.estimates[n]) for n in self.names},
            "units": {n: units[n] for n in self.names},
            "std_error": {n: _num(self.std_error[n]) for n in self.names},
            "ci95": {n: [_num(self.ci95[n][0]), _num(self.ci95[n][1])] for n in self.names},
            "ci95_noise": {n: [_num(self.ci95_noise[n][0]), _num(self.ci95_noise[n][1])] for n in self.names},
            "valve_table_shift": {n: _num(v) for n, v in self.valve_table_shift.items()} or None,
            "correlation": {"names": list(self.names), "matrix": [[_num(v) for v in row] for row in self.correlation]},
            "fit_percent": {e: {c: _num(v) for c, v in ch.items()} for e, ch in self.fit_percent.items()},
            "cost": _num(self.cost),
            "variance_factor": _num(self.variance_factor),
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "seconds": float(self.seconds),
            "warnings": list(self.warnings),
            "intervals_known": all(
                math.isfinite(self.std_error[n]) or self.std_error[n] == math.inf for n in self.names
            ),
            "start": self.start,
            "prefit": None
            if self.prefit is None
            else {
                **self.prefit.to_json(),
                "balance_checks": {c.balance.value: c.to_json() for c in self.balance_checks},
            },
        }

    def json_text(self) -> str:
        """``params.json`` as text (strict JSON)."""
        return json.dumps(self.to_json(), indent=2, allow_nan=False) + "\n"


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# ---------------------------------------------------------------------- covariance
def covariance(H: np.ndarray, C: object | None, n_theta: int) -> tuple[np.ndarray, np.ndarray]:
    """Unscaled covariance ``(J^T J)^-1`` of the first ``n_theta`` unknowns, and a mask of the
    unknowns the data cannot determine.

    With constraints ``C`` (multiple shooting) the inverse is taken on the null space of ``C``.
    Directions whose (normalised) curvature is below ``1e-13`` of the largest are treated as
    undetermined: every parameter with a significant share in them gets an infinite variance.

    Examples
    --------
    >>> cov, bad = covariance(np.array([[4.0, 0.0], [0.0, 0.0]]), None, 2)
    >>> float(cov[0, 0]), bad.tolist()
    (0.25, [False, True])
    """
    H = np.asarray(H, dtype=float)
    if C is not None and getattr(C, "shape", (0,))[0] > 0:
        import scipy.linalg as sla

        Cd = C.toarray() if hasattr(C, "toarray") else np.asarray(C)
        Z = sla.null_space(Cd)
    else:
        Z = np.eye(H.shape[0])
    Hr = Z.T @ H @ Z
    d = np.sqrt(np.maximum(np.diag(Hr), 0.0))
    dn = np.where(d > 0, d, 1.0)
    Hn = Hr / np.outer(dn, dn)
    w, V = np.linalg.eigh(Hn)
    wmax = max(float(w.max()), 1e-300)
    small = (w < 1e-13 * wmax) | (w <= 0)
    winv = np.where(small, 0.0, 1.0 / np.where(small, 1.0, w))
    cov_r = (V * winv) @ V.T / np.outer(dn, dn)
    cov = Z @ cov_r @ Z.T
    # undetermined: a parameter with a significant share in a null direction (scaled unknowns)
    bad = np.zeros(n_theta, dtype=bool)
    if small.any():
        null_dirs = Z @ (V[:, small] / dn[:, None])
        null_dirs /= np.maximum(np.linalg.norm(null_dirs, axis=0), 1e-300)
        bad = np.abs(null_dirs[:n_theta]).max(axis=1) > 1e-3
    return cov[:n_theta, :n_theta], bad


def bandwidth(scores: np.ndarray) -> int:
    """Bartlett-kernel lag window for a score series (Andrews 1991, AR(1) plug-in).

    ``L = 1.1447 (alpha n)^(1/3)``, ``alpha = sum 4 rho^2 s^4 / ((1-rho)^6 (1+rho)^2) /
    sum s^4 / (1-rho)^4`` over the components (``rho`` their lag-1 autocorrelation, capped at
    0.995, ``s^2`` their innovation variance); at most ``n / 2``.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> bandwidth(rng.normal(size=(2000, 2))) <= 3
    True
    """
    S = np.asarray(scores, dtype=float)
    n = S.shape[0]
    if n < 4:
        return 0
    big = float(np.max(np.abs(S))) if S.size else 0.0
    if not math.isfinite(big) or big == 0.0:
        return 0
    S = S / big  # the window is scale-free; this keeps s^4 from overflowing
    num = den = 0.0
    for a in range(S.shape[1]):
        x = S[:, a]
        x0, x1 = x[:-1], x[1:]
        v = float(x0 @ x0)
        if v <= 0:
            continue
        rho = min(max(float(x0 @ x1) / v, -0.995), 0.995)
        s2 = float(np.mean((x1 - rho * x0) ** 2))
        num += 4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2**2 / (1 - rho) ** 4
    if den <= 0:
        return 0
    return int(min(n // 2, math.floor(1.1447 * (num / den * n) ** (1.0 / 3.0))))


def robust_covariance(
    H: np.ndarray, C: object | None, scores: Sequence[tuple[np.ndarray, np.ndarray]], n_theta: int
) -> np.ndarray:
    """Sandwich covariance ``H^-1 Q H^-1`` of the first ``n_theta`` unknowns, robust to
    correlated residuals (model mismatch; Ljung, *System Identification*, Sec. 9.3).

    ``Q`` is the Newey-West estimate of the covariance of the gradient ``J^T r``, summed over the
    (independent) experiments: per experiment the lag products of its per-sample scores with
    Bartlett weights ``1 - l / (L + 1)`` up to the lag window ``L`` of :func:`bandwidth`. With
    constraints the inverse is taken on the null space of ``C``. With white residuals and a
    correct model it agrees with the Gauss-Newton covariance (up to sampling noise).
    """
    H = np.asarray(H, dtype=float)
    nz = H.shape[0]
    Q = np.zeros((nz, nz))
    for idx, S in scores:
        L = bandwidth(S)
        q = S.T @ S
        for lag in range(1, L + 1):
            G = S[lag:].T @ S[:-lag]
            q += (1.0 - lag / (L + 1.0)) * (G + G.T)
        Q[np.ix_(idx, idx)] += q
    if C is not None and getattr(C, "shape", (0,))[0] > 0:
        import scipy.linalg as sla

        Z = sla.null_space(C.toarray() if hasattr(C, "toarray") else np.asarray(C))
    else:
        Z = np.eye(nz)
    Hr = Z.T @ H @ Z
    Hi = np.linalg.pinv(Hr, rcond=1e-13, hermitian=True)
    cov = Z @ Hi @ (Z.T @ Q @ Z) @ Hi @ Z.T
    return cov[:n_theta, :n_theta]


def cluster_covariance(
    H: np.ndarray,
    C: object | None,
    scores: Sequence[tuple[np.ndarray, np.ndarray]],
    groups: Sequence[int],
    n_theta: int,
) -> np.ndarray:
    """Sandwich covariance ``H^-1 Q H^-1`` with the score summed over whole windows (clusters).

    ``Q = G/(G-1) sum_c q_c q_c^T``, ``q_c`` the gradient contribution of cluster ``c`` (the
    windows with equal ``groups`` entry: a slide and the still phase it continues), ``G`` the
    number of clusters. Residuals correlated over a whole window (model mismatch that differs
    from one motion to the next: a valve curve off at one opening, a break-away the model cannot
    follow) make the clusters pull the parameters apart; the Newey-West window of
    :func:`robust_covariance` sees only short correlations. ``0`` with fewer than two clusters.

    Examples
    --------
    >>> H = np.eye(1) * 4.0
    >>> sc = [(np.array([0]), np.array([[1.0], [1.0]])), (np.array([0]), np.array([[-1.0], [-1.0]]))]
    >>> float(cluster_covariance(H, None, sc, [0, 1], 1)[0, 0])  # 2/1 * (4 + 4) / 16
    1.0
    """
    H = np.asarray(H, dtype=float)
    nz = H.shape[0]
    sums: dict[int, np.ndarray] = {}
    for (idx, S), gr in zip(scores, groups, strict=True):
        q = sums.setdefault(int(gr), np.zeros(nz))
        q[idx] += S.sum(axis=0)
    G = len(sums)
    if G < 2:
        return np.zeros((n_theta, n_theta))
    Q = sum(np.outer(q, q) for q in sums.values()) * G / (G - 1.0)
    if C is not None and getattr(C, "shape", (0,))[0] > 0:
        import scipy.linalg as sla

        Z = sla.null_space(C.toarray() if hasattr(C, "toarray") else np.asarray(C))
    else:
        Z = np.eye(nz)
    Hi = np.linalg.pinv(Z.T @ H @ Z, rcond=1e-13, hermitian=True)
    cov = Z @ Hi @ (Z.T @ Q @ Z) @ Hi @ Z.T
    return cov[:n_theta, :n_theta]


def identifiability_warnings(
    names: Sequence[str],
    estimates: Mapping[str, float],
    std_error: Mapping[str, float],
    ci95: Mapping[str, tuple[float, float]],
    correlation: np.ndarray,
) -> tuple[list[str], tuple[str, ...]]:
    """Warnings naming the poorly identifiable parameters, with the experiment that would help,
    and the names of those parameters.

    A parameter is poorly identifiable when its 95 % interval is wider than its estimate (or
    undetermined), or when its correlation with another parameter exceeds 0.95 in magnitude.

    Examples
    --------
    >>> w, bad = identifiability_warnings(["F_s0"], {"F_s0": 300.0}, {"F_s0": 200.0},
    ...                                   {"F_s0": (-92.0, 692.0)}, np.eye(1))
    >>> bad, "slow-speed ramps" in w[0]
    (('F_s0',), True)
    """
    units = model_parameter_units()
    out = []
    flagged: list[str] = []
    for n in names:
        lo, hi = ci95[n]
        est = estimates[n]
        if math.isnan(std_error[n]):
            continue  # interval unknown (unreliable Jacobian): no claim either way
        if not math.isfinite(std_error[n]) or hi - lo > abs(est):
            flagged.append(n)
        if not math.isfinite(std_error[n]):
            out.append(
                f"{n} is not identifiable from these experiments (the data do not determine "
                f"it; its confidence interval is unbounded). To identify it, add "
                f"{EXPERIMENT_ADVICE.get(n, _MEASURE)}; or fix it (remove it from free)."
            )
        elif hi - lo > abs(est):
            out.append(
                f"{n} is poorly identifiable from these experiments: its 95 % CI "
                f"[{lo:.4g}, {hi:.4g}] {units[n]} is wider than the estimate {est:.4g} "
                f"{units[n]}. To identify it, add {EXPERIMENT_ADVICE.get(n, _MEASURE)}; "
                f"or fix it at a datasheet value (remove it from free)."
            )
    k = len(names)
    for i in range(k):
        for j in range(i + 1, k):
            r = correlation[i, j]
            if math.isfinite(r) and abs(r) > 0.95:
                a, b = names[i], names[j]
                flagged += [a, b]
                adv = EXPERIMENT_ADVICE.get(a, _MEASURE)
                adv_b = EXPERIMENT_ADVICE.get(b, _MEASURE)
                more = adv if adv == adv_b else f"{adv}; for {b}: {adv_b}"
                out.append(
                    f"{a} and {b} are strongly correlated (r = {r:+.3f}): the data determine "
                    f"mainly a combination of them, so both are poorly identifiable "
                    f"separately. To separate them, add for {a}: {more}."
                )
    return out, tuple(n for n in names if n in flagged)


# ---------------------------------------------------------------------- parameters
def updated_parameters(params: ParameterSet, estimates: Mapping[str, float]) -> ParameterSet:
    """The parameter set with the estimates applied (``valve_gain`` scales the valve table).

    A changed valve gain invalidates stored operating-point flows, so they are then recomputed
    from the valve by later stages (``QL_hat``, ``C_q``, ``C_qp`` set to ``None``).
    """
    changes = {n: float(v) for n, v in estimates.items() if n != "valve_gain"}
    out = params.replace(**changes)
    if "valve_gain" in estimates:
        op = out.operating_point
        out = out.replace(
            valve=out.valve.scaled(float(estimates["valve_gain"])),
            operating_point=dataclasses.replace(op, QL_hat=None, C_q=None, C_qp=None),
        )
    return out


# ---------------------------------------------------------------------- report
def _fmt_si(name: str, v: float) -> str:
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.5g}"


def report_markdown(result: FitResult, *, job: IdentificationJob | None = None, figures: Sequence[str] = ()) -> str:
    """The ``report.md`` of an identification (Markdown)."""
    units = model_parameter_units()
    L = ["# Identification report", ""]
    if result.job_source:
        L.append(f"Job: `{result.job_source}`")
        L.append("")
    status = "converged" if result.converged else "**NOT CONVERGED**"
    L += [
        f"Solver: projected Levenberg-Marquardt on exact CasADi Jacobians (Gauss-Newton Hessian); "
        f"{status} after {result.iterations} iterations ({result.message}); "
        f"{result.seconds:.2f} s.",
        "",
        f"Final cost 1/2 sum r^2 = {result.cost:.6g} over N = {result.n_residuals} weighted "
        f"residuals; variance factor sum r^2/(N-n) = {result.variance_factor:.4g} "
        f"(about 1 when the model explains the data down to the noise).",
        "",
    ]
    if result.warnings:
        L += ["## Warnings", ""]
        L += [f"- {w}" for w in result.warnings]
        L.append("")
    L += _prefit_markdown(result)
    L += [
        "## Estimates",
        "",
        "Standard error = the larger of the Gauss-Newton one (white noise at the stated levels, "
        "times the variance factor if above 1) and the robust sandwich one (Newey-West, for "
        "time-correlated residuals left by model mismatch). "
        + (
            "The 95 % CI is the noise's interval (estimate +- t * std. error) widened on each side "
            "by the table shift: how far the estimate moves when the valve table is interpolated "
            "the other way (the part of the uncertainty that comes from the table's resolution). "
            if result.valve_table_shift
            else "The intervals are the noise part of the uncertainty. "
        )
        + "Where the model is not the rig otherwise (friction law, valve, spool), the estimates are "
        "the values with which the model best reproduces these logs and may differ from the rig's "
        "own by more than the interval (identification guide, Limits).",
        "",
        "| parameter | initial | estimate | std. error | (Gauss-Newton / robust) | table shift | 95 % CI | "
        "rel. CI half-width | unit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for n in result.names:
        est = result.estimates[n]
        se = result.std_error[n]
        lo, hi = result.ci95[n]
        rel = (hi - lo) / 2 / abs(est) if est != 0 and math.isfinite(se) else math.inf
        rel_s = f"{100 * rel:.3g} %" if math.isfinite(rel) else ("unknown" if math.isnan(se) else "unbounded")
        parts = f"{_fmt_si(n, result.std_error_gn[n])} / {_fmt_si(n, result.std_error_robust[n])}"
        shift = result.valve_table_shift.get(n)
        shift_s = "-" if shift is None else f"{shift:+.3g}"
        L.append(
            f"| {n} | {_fmt_si(n, result.initial[n])} | {_fmt_si(n, est)} | {_fmt_si(n, se)} | "
            f"{parts} | {shift_s} | [{_fmt_si(n, lo)}, {_fmt_si(n, hi)}] | {rel_s} | {units[n]} |"
        )
    L.append("")
    L += [
        "## Correlation of the estimates",
        "",
        "| | " + " | ".join(result.names) + " |",
        "|---" * (len(result.names) + 1) + "|",
    ]
    for i, n in enumerate(result.names):
        row = [f"{v:+.3f}" if math.isfinite(v) else "n/a" for v in result.correlation[i]]
        L.append(f"| {n} | " + " | ".join(row) + " |")
    L.append("")
    L += [
        "## Experiments and fit (NRMSE fit %, as MATLAB `compare`)",
        "",
        "| experiment | kind | samples | rate | shooting | channel | noise level | fit % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in result.experiments:
        fs = (e.t.size - 1) / (e.t[-1] - e.t[0]) if e.t.size > 1 else float("nan")
        shoot = e.shooting.value + (f" ({e.intervals} intervals)" if e.intervals > 1 else "")
        if e.windows > 1:
            shoot += f", {e.windows} windows cut at rests"
        for k, c in enumerate(e.channels):
            sig, given = e.noise[c]
            unit = channel_for(c).unit
            src = "given" if given else "estimated"
            first = k == 0
            L.append(
                f"| {e.name if first else ''} | {e.kind.value if first else ''} | "
                f"{e.t.size if first else ''} | {f'{fs:.0f} Hz' if first else ''} | "
                f"{shoot if first else ''} | {c} | {sig:.3g} {unit} ({src}) | "
                f"{e.fit_percent[c]:.2f} |"
            )
    L.append("")
    est_x0 = [(e.name, e.x0) for e in result.experiments]
    if job is not None:
        L += [
            "## Model",
            "",
            f"Parameter set: {job.params.name or job.params.source}; valve: "
            f"{job.params.valve.describe()}; spool dynamics in the fitted model: "
            f"{_spool_text(job)}; RK4 step <= {job.options.max_step * 1e3:g} ms.",
            "",
        ]
    L += ["## Initial states used", "", "| experiment | " + "state values (SI) |", "|---|---|"]
    for name, x0 in est_x0:
        L.append(f"| {name} | " + ", ".join(f"{k} = {v:.6g}" for k, v in x0.items()) + " |")
    L.append("")
    L += ["## Updated parameter set (datasheet units)", "", result.params.table(), ""]
    if figures:
        L += ["## Figures", ""]
        L += [f"![{f}]({f})" for f in figures]
        L.append("")
    return "\n".join(L)


_EXAMPLE = FitResult(
    ("c_s",),
    {"c_s": 1e-3},
    {"c_s": 1e-3},
    {"c_s": 1e-4},
    {"c_s": 1e-4},
    {"c_s": 1e-4},
    {"c_s": (0.0, 1.0)},
    {"c_s": (8e-4, 1.2e-3)},
    np.eye(1),
    0.0,
    1.0,
    10,
    9,
    True,
    1,
    "",
    0.0,
    (),
    {},
    (),
    None,
)  # for the doctest only


def _prefit_markdown(result: FitResult) -> list[str]:
    """The pre-fit section of the report: values, sources, start choice, friction curve table."""
    pre = result.prefit
    if pre is None:
        return []
    units = model_parameter_units()
    L = [
        "## Pre-fit (linear, from the data's own physics)",
        "",
        "Friction from the force balance F_f = F_act - m a - F_ext on the sliding samples (Eq. 1 "
        "solved for Eq. 9), leakage from the pressure drift in closed-valve rests (Eqs. 4-5).",
        "",
        "| parameter | pre-fit | initial | final estimate | unit | from |",
        "|---|---|---|---|---|---|",
    ]
    for n in result.names:
        v = pre.values.get(n)
        vs = f"{v:.5g}" if v is not None else "-"
        src = pre.sources.get(n, "not determined by the pre-fit")
        L.append(f"| {n} | {vs} | {result.initial[n]:.5g} | {result.estimates[n]:.5g} | {units[n]} | {src} |")
    L.append("")
    if result.start_costs:
        L.append(
            "Start of the fit: "
            + "; ".join(f"{k}: cost {v:.6g}" for k, v in result.start_costs.items())
            + f". The fit started from the **{result.start}** (the lower cost)."
        )
        L.append("")
    if pre.table:
        th = {n: result.estimates.get(n, float(getattr(result.params, n))) for n in FRICTION}
        L += [
            f"Friction curve ({pre.friction_samples} sliding samples, RMS residual "
            f"{pre.friction_rms:.3g} N): median force-balance friction per speed bin against the "
            f"pre-fit's Eq. 9 and the fitted one.",
            "",
            "| v (mm/s) | data F_f (N) | pre-fit F_f (N) | fitted F_f (N) | samples |",
            "|---|---|---|---|---|",
        ]
        L += [
            f"| {v:.3g} | {fd:.1f} | {fm:.1f} | {float(friction_law(np.array([v * 1e-3]), th)[0]):.1f} | {k} |"
            for v, fd, fm, k in pre.table
        ]
        L.append("")
    for c in result.balance_checks:
        if not c.reference:
            verdict = (
                f"is not judged: the pre-fit's leakage leaves {c.rms_prefit:.3g} times the pressure noise in the "
                f"rests (more than {BALANCE_RATIO:g}), so something besides the leakage moves the pressures there "
                f"(a valve that does not close: overlap, hysteresis, a command offset)"
            )
        elif c.contradicts:
            verdict = f"**contradicts** what the logs measure (more than {BALANCE_RATIO:g} times): see the warnings"
        else:
            verdict = f"is consistent with what the logs measure (at most {BALANCE_RATIO:g} times)"
        L += [
            f"Balance check ({c.balance.value}): the fitted {c.balance.law} on the {c.balance.samples} leaves "
            f"{c.amount(c.rms_fitted)} "
            f"rms, the pre-fit's {c.amount(c.rms_prefit)} ({c.ratio:.3g} times as much): the fit {verdict}.",
            "",
        ]
    return L


def _spool_text(job: IdentificationJob) -> str:
    s = job.spool
    if s is None:
        return "none"
    if s.n_states == 1:
        return f"first order, tau = {s.tau * 1e3:g} ms (known, not fitted)"
    return f"second order, f_n = {s.f_n:g} Hz, zeta = {s.zeta:g} (known, not fitted)"
