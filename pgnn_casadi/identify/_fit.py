"""Grey-box identification: least squares on the symbolic model with exact CasADi Jacobians.

Fits any subset of the 17 model parameters (:data:`pgnn_casadi.plant.MODEL_PARAMETERS`) to one
or more experiment logs, as the paper does for friction and leakage (Sec. 2.1.1, Eqs. 4, 5, 9)
and for the material (Sec. 2.1.2, Eqs. 11-13):

* residuals of the fitted channels weighted by their noise levels (given or estimated);
* the model simulated exactly as :class:`~pgnn_casadi.sim.Simulator` does (RK4 sub-steps,
  ``mapaccum``), with forward sensitivities by CasADi AD, so the Jacobian is exact;
* single or multiple shooting, scaled unknowns, bounds, fixed parameters, initial states taken
  from the log or estimated;
* a projected Levenberg-Marquardt method on the Gauss-Newton model
  (:mod:`pgnn_casadi.identify`), and the Gauss-Newton covariance for standard errors,
  95 % intervals, correlations and identifiability warnings (:mod:`pgnn_casadi.identify`).

Typical use::

    job = load_job("identification/paper_rig/job.toml")
    result = identify(job)
    write_outputs(result, "out/", job=job)

Examples
--------
Recover the viscous friction of the paper's cylinder from a short step response simulated with the
fit's own integrator (fixed RK4 sub-steps, ``error_control=None``), so the model is exact:

>>> import numpy as np
>>> from pgnn_casadi.plant import paper_parameters
>>> from pgnn_casadi.plant import FreeCylinder
>>> from pgnn_casadi.sim import Simulator, SimulationSettings
>>> ps = paper_parameters()
>>> cfg = FreeCylinder(ps)
>>> sim = Simulator(cfg, SimulationSettings(fs=500.0, max_step=2.5e-4, error_control=None))
>>> u = np.r_[np.zeros(5), np.full(95, 14.0)]
>>> log = sim.run({"u": u}, x0=cfg.state(x=-0.15))
>>> exp = make_experiment(log, name="step", fit=("v_mm_s", "pA_bar", "pB_bar"),
...                       noise={"v_mm_s": 2e-4, "pA_bar": 5e3, "pB_bar": 5e3})
>>> job = IdentificationJob.build(ps, ["sigma"], [exp], initial={"sigma": 1500.0},
...                               options=FitOptions(jit=False, max_step=2.5e-4))
>>> res = identify(job)
>>> res.converged, round(res.estimates["sigma"], 3)
(True, 2000.0)
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import IdentificationError
from ..files import OutputDir, output_dir
from ..plant import ValveLaw, write_parameter_file
from ..sim import channel_for
from ._jit import compiler, is_cached
from ._job import (
    FitOptions,
    IdentificationJob,
    LoggedExperiment,
    LogKind,
    Shooting,
    load_job,
    make_experiment,
    model_parameter_units,
)
from ._prefit import (
    BALANCE_RATIO,
    FRICTION,
    LEAKAGE,
    Balance,
    BalanceCheck,
    PreFit,
    balance_checks,
    prefit,
)
from ._problem import Problem, _NonFinite, estimate_noise
from ._result import (
    ExperimentFit,
    FitResult,
    cluster_covariance,
    covariance,
    identifiability_warnings,
    nrmse_fit,
    report_markdown,
    robust_covariance,
    updated_parameters,
)
from ._solver import Iteration, Point, Separable, solve

__all__ = [
    "LoggedExperiment",
    "ExperimentFit",
    "LogKind",
    "FitOptions",
    "FitResult",
    "IdentificationJob",
    "Iteration",
    "Shooting",
    "estimate_noise",
    "identify",
    "load_job",
    "make_experiment",
    "nrmse_fit",
    "write_outputs",
]

#: Progress callback: receives a message string or an :class:`Iteration`.
Progress = Callable[["str | Iteration"], None]

#: Iterations of the table check's refit (from the estimates, with the table's other interpolant):
#: the shift is a small change of the model, which Gauss-Newton resolves in a step or two.
TABLE_CHECK_ITER = 10


def _t_quantile(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom (1.96 for large dof)."""
    from scipy.special import stdtrit  # scipy.stats would cost half a second to import

    return float(stdtrit(max(dof, 1), 0.975))


def identify(
    job: IdentificationJob,
    *,
    options: FitOptions | None = None,
    progress: Progress | None = None,
) -> FitResult:
    """Fit the job's free parameters; see the module docstring.

    Parameters
    ----------
    job
        A validated job (:func:`load_job` or :meth:`IdentificationJob.build`).
    options
        Solver options; default: the job's own (``[solver]`` and ``[simulation]`` sections).
    progress
        Called with status messages (``str``) and after every iteration (:class:`Iteration`).

    Returns
    -------
    FitResult
        Also when the iteration limit is reached (then ``converged`` is false and a warning says
        so).

    Raises
    ------
    IdentificationError
        If the model cannot be simulated at the initial values (e.g. NaN).
    """
    opts = options if options is not None else job.options
    say = progress if progress is not None else (lambda _m: None)
    t_start = time.perf_counter()
    jit = opts.jit if opts.jit is not None else compiler() is not None
    problem = Problem(job, jit=False, max_step=opts.max_step, timing_noise=opts.timing_noise, threads=opts.threads)
    if jit:
        problem = _compile(job, problem, opts, say)
    n_res = problem.n_residuals
    say(
        f"{len(job.experiments)} experiment(s), {n_res} residuals, {problem.nz} unknowns "
        f"({problem.n_theta} parameters), {problem.n_constraints} continuity constraints; "
        f"{len(problem.chains)} independent simulation(s) on {problem.workers(len(problem.chains))} thread(s)"
    )

    evaluate, costs = _callbacks(problem)

    # the windows' own unknowns (initial states, nodes) separate once the parameters are held
    separable = Separable(problem.chain_unknowns, problem.evaluate_many, problem.chain_costs)
    lo, hi = problem.bounds()
    theta_init = np.array([job.initial[n] for n in job.free])
    pre = prefit(job) if opts.prefit else None
    start_costs: dict[str, float] = {}
    candidates = [("initial values", theta_init)]
    if pre is not None:
        theta_pre = np.array([pre.values.get(n, job.initial[n]) for n in job.free])
        candidates.append(("pre-fit", theta_pre))
    first_error = None
    for (label, th), c in zip(candidates, costs([problem.z0(th) for _, th in candidates]), strict=True):
        if not math.isfinite(c):
            try:  # again, for the name of the experiment that fails
                evaluate(problem.z0(th), False)
            except FloatingPointError as exc:
                first_error = first_error or str(exc)
        start_costs[label] = c
    start = min(start_costs, key=lambda k: start_costs[k])
    if not math.isfinite(start_costs[start]):
        raise IdentificationError(
            f"{job.source or 'job'}: the model cannot be simulated at the initial values "
            f"(experiment {first_error}: NaN or inf); check [initial], the initial states and the inputs"
        )
    if len(start_costs) > 1:
        say(
            "start: "
            + ", ".join(f"{k} cost {v:.6g}" for k, v in start_costs.items())
            + f"; the fit starts from the {start}"
        )
    outcome = None
    for start in sorted(start_costs, key=lambda k: start_costs[k]):
        if not math.isfinite(start_costs[start]):
            continue
        theta_start = dict(candidates)[start]
        z0 = problem.z0(theta_start)
        try:
            outcome = solve(
                evaluate,
                z0,
                lo,
                hi,
                max_iter=opts.max_iter,
                tolerance=opts.tolerance,
                progress=say,
                probe=problem.n_theta,
                n_residuals=n_res,
                costs=costs,
                separable=separable,
            )
            break
        except FloatingPointError as exc:
            say(f"the sensitivities overflow at the {start} ({exc}); trying the next start")
    if outcome is None:
        raise IdentificationError(
            f"{job.source or 'job'}: the model's sensitivities overflow at every start (the simulated piston "
            f"stick-slips where the friction's Stribeck branch is unstable); give [initial] values closer to "
            f"the rig's or fit logs with fewer rests in the motion. A log of a clamped piston is "
            f'kind = "prescribed_motion" with inputs = {{ x = "...", v = "0 m/s" }}, not a free experiment'
        )
    say(outcome.message)
    z = outcome.z
    pt = outcome.point
    nt = problem.n_theta
    n_unknown = problem.nz - problem.n_constraints
    dof = max(n_res - n_unknown, 1)
    vf = 2.0 * pt.cost / dof
    final = pt  # the solver's last point carries the Jacobian and the score series
    cov_s, bad = covariance(final.H, final.C, nt)
    factor = max(1.0, vf)
    scales = problem.scales
    cov_gn = cov_s * np.outer(scales, scales) * factor
    se_gn = np.sqrt(np.maximum(np.diag(cov_gn), 0.0))
    cov_rb = robust_covariance(final.H, final.C, final.scores, nt) * np.outer(scales, scales)
    groups = _clusters(problem)
    cov_cl = cluster_covariance(final.H, final.C, final.scores, groups, nt) * np.outer(scales, scales)
    se_rb = np.sqrt(np.maximum(np.maximum(np.diag(cov_rb), np.diag(cov_cl)), 0.0))
    se = np.maximum(se_gn, se_rb)
    se[bad] = math.inf
    se_gn[bad] = math.inf
    se_rb[bad] = math.inf
    cov = cov_gn
    theta = problem.theta(z)
    tq = _t_quantile(dof)
    names = job.free
    # the estimates did not move from the start: nothing was fitted (report it, never "converged")
    if outcome.converged and np.array_equal(theta, theta_start) and vf > 2.0:
        outcome = dataclasses.replace(
            outcome,
            converged=False,
            message=(
                "stopped at the start values: no step was taken although the residuals are "
                f"{math.sqrt(vf):.3g} times the noise; the cost hardly depends on the parameters there"
            ),
        )
    est = {n: float(v) for n, v in zip(names, theta, strict=True)}
    std = {n: float(v) for n, v in zip(names, se, strict=True)}
    std_gn = {n: float(v) for n, v in zip(names, se_gn, strict=True)}
    std_rb = {n: float(v) for n, v in zip(names, se_rb, strict=True)}
    ci = {n: (est[n] - tq * std[n], est[n] + tq * std[n]) for n in names}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se_gn, se_gn)
    corr[np.ix_(bad, np.ones(nt, bool))] = np.nan
    corr[np.ix_(np.ones(nt, bool), bad)] = np.nan
    for i in range(nt):
        corr[i, i] = 1.0 if not bad[i] else np.nan
    reliable, why = _jacobian_reliable(outcome, se_gn, bad)
    kinked = _quadratic_check(costs, z, problem, pt, se / scales, bad) if reliable else {}
    if not reliable:
        std = {n: math.nan for n in names}
        ci = {n: (math.nan, math.nan) for n in names}
    else:
        reasons = []  # every parameter's reason (a kink at one parameter says nothing of the others)
        for n, reason in kinked.items():
            std[n] = math.nan
            ci[n] = (math.nan, math.nan)
            reasons.append(reason)
        confirmed = _profile_flat(costs, z, problem, bad, pt.cost, factor)
        for j, n in enumerate(names):
            if bad[j] and not confirmed[j]:
                # the Gauss-Newton matrix is singular in this parameter, but the cost does rise when
                # it moves: the Jacobian is unreliable here (a kink), not the data uninformative
                std[n] = math.nan
                ci[n] = (math.nan, math.nan)
                reasons.append(
                    f"the Gauss-Newton matrix is singular in {n} but the cost rises when it moves "
                    f"(a kink of the model at the estimate): its interval is unknown"
                )
        why = "; ".join(reasons)
    warnings, flagged = _warnings(job, problem, outcome, est, std, ci, corr, vf, z)
    if not reliable or why:
        warnings.insert(0, f"confidence intervals unknown: {why}")
    ci_noise = dict(ci)
    shift: dict[str, float] = {}
    if opts.table_check and job.params.valve.law is ValveLaw.TABLE:
        shift, failed = _table_shift(job, opts, z, theta, say)
        if failed:
            warnings.append(failed)
        for n, d in shift.items():
            lo_n, hi_n = ci[n]
            ci[n] = (lo_n - abs(d), hi_n + abs(d))  # NaN (unknown) stays unknown
    if start == "pre-fit" and job.initial_given:
        warnings.append(
            f"the [initial] values gave a cost of {start_costs['initial values']:.6g}, the pre-fit "
            f"{start_costs['pre-fit']:.6g}: the fit started from the pre-fit ("
            + ", ".join(f"{n} = {theta_start[j]:.4g}" for j, n in enumerate(names))
            + "); see the pre-fit section of the report"
        )
    stuck = stuck_at_start(names, theta, theta_start, vf, start)
    if stuck and outcome.converged:
        warnings.append(stuck)
    values = {n: est.get(n, float(getattr(job.params, n))) for n in FRICTION + LEAKAGE}
    checks = tuple(c for c in balance_checks(pre, values) if any(n in names for n in _JUDGES[c.balance]))
    warnings += _balance_warnings(checks, pre, est, names)
    experiments, fit_pct = _experiment_fits(problem, z)
    params = updated_parameters(job.params, est)
    return FitResult(
        names=names,
        estimates=est,
        initial=dict(job.initial),
        std_error=std,
        std_error_gn=std_gn,
        std_error_robust=std_rb,
        bounds=dict(job.bounds),
        ci95=ci,
        ci95_noise=ci_noise,
        valve_table_shift=shift,
        correlation=corr,
        cost=float(pt.cost),
        variance_factor=float(vf),
        n_residuals=n_res,
        dof=dof,
        converged=outcome.converged,
        iterations=outcome.iterations,
        message=outcome.message,
        seconds=time.perf_counter() - t_start,
        warnings=tuple(warnings),
        fit_percent=fit_pct,
        experiments=experiments,
        params=params,
        history=outcome.history,
        job_source=job.source,
        poorly_identifiable=flagged,
        prefit=pre,
        balance_checks=checks,
        start=start,
        start_costs=start_costs,
    )


def _callbacks(
    problem: Problem,
) -> tuple[Callable[[np.ndarray, bool], Point], Callable[[list[np.ndarray]], list[float]]]:
    """The solver's ``evaluate`` (a model that cannot be simulated raises ``FloatingPointError``)
    and ``costs`` (the cost at each point, inf where it cannot be simulated, all at once)."""

    def evaluate(z: np.ndarray, jacobian: bool) -> Point:
        try:
            return problem.evaluate(z, jacobian=jacobian)
        except _NonFinite as exc:
            raise FloatingPointError(exc.experiment) from None

    def costs(zs: list[np.ndarray]) -> list[float]:
        return [math.inf if r is None else r.cost for r in problem.evaluate_many(zs)]

    return evaluate, costs


def table_check_job(job: IdentificationJob) -> IdentificationJob:
    """``job`` with its valve table interpolated the other way (:attr:`ValveInterpolation.other`).

    This is the model the table check refits with; the fit runs it only for a valve given as a
    table (an orifice law has no interpolant to swap).
    """
    valve = job.params.valve
    alt_valve = dataclasses.replace(valve, interpolation=valve.interpolation.other)
    return dataclasses.replace(job, params=job.params.replace(valve=alt_valve))


def _table_shift(
    job: IdentificationJob, opts: FitOptions, z: np.ndarray, theta: np.ndarray, say: Progress
) -> tuple[dict[str, float], str]:
    """How far the estimates move when the valve table is interpolated the other way.

    A table samples the valve's flow on a grid; between its points the flow is the interpolant's,
    not the valve's. The fit is repeated from its own end point (``TABLE_CHECK_ITER`` iterations)
    with :attr:`ValveInterpolation.other` of the table; the difference of the estimates is the
    part of their uncertainty that comes from the table's resolution. Returns ``(shift by name,
    "")``, or ``({}, warning)`` when the refit cannot be made.
    """
    alt_job = table_check_job(job)
    alt_valve = alt_job.params.valve
    jit = opts.jit if opts.jit is not None else compiler() is not None
    say(
        f"table check: refitting with the valve table interpolated {alt_valve.interpolation.value}ly "
        f"(how far the table's resolution moves the estimates)"
    )
    try:
        alt = Problem(alt_job, jit=False, max_step=opts.max_step, timing_noise=opts.timing_noise, threads=opts.threads)
        if jit:
            alt = _compile(alt_job, alt, opts, say)
        evaluate, costs = _callbacks(alt)
        lo, hi = alt.bounds()
        out = solve(
            evaluate,
            z,
            lo,
            hi,
            max_iter=TABLE_CHECK_ITER,
            tolerance=opts.tolerance,
            probe=alt.n_theta,
            n_residuals=alt.n_residuals,
            costs=costs,
            separable=Separable(alt.chain_unknowns, alt.evaluate_many, alt.chain_costs),
        )
    except FloatingPointError as exc:
        return {}, (
            f"table check: the model with the valve table interpolated {alt_valve.interpolation.value}ly cannot "
            f"be simulated at the estimates ({exc}); the intervals hold the noise part only"
        )
    th_alt = alt.theta(out.z)
    return {n: float(th_alt[j] - theta[j]) for j, n in enumerate(job.free)}, ""


def _clusters(problem: Problem) -> list[int]:
    """Cluster of every window for :func:`cluster_covariance`: a chained slide joins its still phase."""
    out: list[int] = []
    for k, d in enumerate(problem.data):
        out.append(out[-1] if d.chained and k > 0 else k)
    return out


def _jacobian_reliable(outcome: object, se_gn: np.ndarray, bad: np.ndarray) -> tuple[bool, str]:
    """Whether the Gauss-Newton intervals at the end mean anything, and if not, why."""
    if not outcome.converged:
        return False, f"the fit did not converge ({outcome.message}); the Jacobian at the last iterate is no basis"
    # a matrix singular in every parameter is left to the profile test (_profile_flat): a near-null
    # direction at a kink (the F_s0-c_s valley of the stick band) gives every parameter a share in
    # it although the data determine most of them; only a flat profile calls one undetermined
    if not np.all(np.isfinite(se_gn) | bad):
        return False, "the Gauss-Newton covariance is not finite"
    return True, ""


#: Relative change below which a parameter counts as not moved from its start value.
STUCK_RELATIVE = 1e-4


def stuck_at_start(
    names: Sequence[str], theta: np.ndarray, theta_start: np.ndarray, vf: float, start: str
) -> str | None:
    """A warning naming the parameters a fit left at their start values, if any (else ``None``).

    A parameter that ended within ``STUCK_RELATIVE`` (0.01 %) of its start while the residuals are
    above the noise (variance factor above 2) was not fitted from the data: the solver stopped
    without moving it (at a kink of the model, the stick band, its steps there are tiny). A fit
    whose every estimate equals its start exactly is reported not converged instead (and gets no
    such warning: the caller adds it to converged fits only).

    Examples
    --------
    >>> w = stuck_at_start(["sigma", "C_i"], np.array([1100.0, 1.2e-12]), np.array([1100.0, 0.8e-12]), 205.0,
    ...                    "initial values")
    >>> w.startswith("sigma ended within 0.01 % of its start value (the initial values: sigma = 1100)")
    True
    >>> stuck_at_start(["sigma"], np.array([1100.0]), np.array([1100.0]), 1.1, "pre-fit") is None
    True
    >>> stuck_at_start(["sigma"], np.array([1100.01]), np.array([1100.0]), 205.0, "pre-fit")[:24]
    'sigma ended within 0.01 '
    """
    if not vf > 2.0:
        return None
    idx = [
        j
        for j in range(len(names))
        if abs(float(theta[j]) - float(theta_start[j])) <= STUCK_RELATIVE * max(abs(float(theta_start[j])), 1e-300)
    ]
    if not idx:
        return None
    which = ", ".join(names[j] for j in idx)
    values = ", ".join(f"{names[j]} = {float(theta_start[j]):.4g}" for j in idx)
    one = len(idx) == 1
    again = (
        "fit again with prefit = false from [initial] values of your own"
        if start == "pre-fit"
        else "fit again from the pre-fit (prefit = true) or other [initial] values"
    )
    return (
        f"{which} ended within {100 * STUCK_RELATIVE:g} % of {'its start value' if one else 'their start values'} "
        f"(the {start}: {values}) although the residuals are {math.sqrt(vf):.3g} times the noise: the solver "
        f"stopped without moving {'it' if one else 'them'} (at a kink of the model, the stick band, its "
        f"steps in {'it' if one else 'them'} are tiny), so read {'it' if one else 'them'} as the start, not "
        f"as fitted from the data; {again} and compare the costs"
    )


def _quadratic_check(
    costs: Callable[[list[np.ndarray]], list[float]],
    z: np.ndarray,
    problem: Problem,
    pt: Point,
    se: np.ndarray,
    bad: np.ndarray,
) -> dict[str, str]:
    """The parameters at whose interval scale the Gauss-Newton model fails, with the reason.

    Each parameter is moved by its standard error ``se`` (scaled units) to both sides, the others
    held. At a minimum where the Gauss-Newton model holds, the cost rises on both sides, on
    average by ``H d^2 / 2`` (odd, smooth nonlinearity cancels in the average); a rise outside a
    third to three times that, or a fall on one side, means a kink of the model near the estimate
    (the stick band, a valve blend): the one-sided Jacobian there is no basis for an interval.
    Skipped with continuity constraints (multiple shooting).
    """
    out: dict[str, str] = {}
    if problem.n_constraints:
        return out  # multiple shooting: a parameter moved alone breaks the continuity
    lo, hi = problem.bounds()
    probes: list[tuple[int, float, np.ndarray]] = []  # (parameter, its move, the point)
    for j in range(problem.n_theta):
        if bad[j] or not math.isfinite(se[j]) or se[j] <= 0:
            continue
        for sgn in (1.0, -1.0):
            zz = z.copy()
            zz[j] = min(max(z[j] + sgn * se[j], lo[j]), hi[j])
            if zz[j] != z[j]:
                probes.append((j, zz[j] - z[j], zz))
    values = costs([zz for _, _, zz in probes])  # at once: every probe's experiments on the threads
    for j in range(problem.n_theta):
        rises = [
            (c - pt.cost, 0.5 * float(pt.H[j, j]) * d * d if math.isfinite(c) else 0.0)
            for (k, d, _), c in zip(probes, values, strict=True)
            if k == j
        ]
        if not rises:
            continue
        act = sum(r for r, _ in rises) / len(rises)
        pred = sum(p for _, p in rises) / len(rises)
        if min(r for r, _ in rises) < 0 or not (pred / 3.0 <= act <= 3.0 * pred):
            n = problem.free[j]
            out[n] = (
                f"the cost does not follow the Gauss-Newton model at the estimate: moving {n} by one "
                f"standard error changes it by {', '.join(f'{r:.4g}' for r, _ in rises)}, the model "
                f"predicts {pred:.4g} (a kink of the model near the estimate: stick band or valve "
                f"blend); the interval of {n} is unknown"
            )
    return out


def _profile_flat(
    costs: Callable[[list[np.ndarray]], list[float]],
    z: np.ndarray,
    problem: Problem,
    bad: np.ndarray,
    cost: float,
    factor: float,
) -> np.ndarray:
    """For every parameter the Gauss-Newton matrix calls undetermined: does the cost stay flat?

    The parameter is moved by -50 % and +100 % (kind scale if zero), the other unknowns held; if
    the cost rises by more than the 95 % threshold (chi^2_1: 1.92 times the variance factor) on
    either side, the data do determine it and the singular matrix is an artefact of a kink.
    """
    out = np.ones(bad.size, dtype=bool)
    lo, hi = problem.bounds()
    probes: list[tuple[int, np.ndarray]] = []
    for j in np.nonzero(bad)[0]:
        for f in (0.5, 2.0):
            zz = z.copy()
            zz[j] = z[j] * f if z[j] != 0 else z[j] + (f - 1.0)
            zz[j] = min(max(zz[j], lo[j]), hi[j])
            probes.append((j, zz))
    for (j, _), c in zip(probes, costs([zz for _, zz in probes]), strict=True):
        if c - cost > 1.92 * factor:
            out[j] = False
    return out


def _compile(job: IdentificationJob, problem: Problem, opts: FitOptions, say: Progress) -> Problem:
    missing = set()
    for d in problem.data:
        for fn in problem._build(d):  # the uncompiled Functions: their C source is the cache key
            if not is_cached(fn):
                missing.add(id(fn))
    missing = len(missing)
    if missing:
        say(
            f"compiling {missing} model Function(s) with the C compiler (once; cached for later "
            f"runs, about 10-30 s each)"
        )
    compiled_problem = problem.compiled()
    compiled_problem.functions_ready()
    return compiled_problem


def _unused_x0(problem: Problem) -> list[str]:
    """A warning per experiment whose ``x0`` lists states its first window does not have.

    A log cut into windows (``windows = "auto"``) estimates ``x0``'s states in its first window
    only; a first window where the piston rests is a prescribed motion, whose only states are the
    pressures (and the spool's), and every later slide starts at its logged position, from rest,
    with its start pressures estimated. So ``x`` or ``v`` in ``x0`` is then estimated nowhere.
    """
    by_states: dict[tuple[str, ...], list[str]] = {}  # one warning per set of unused states
    for d in problem.data:
        if d.window[0] != 0:
            continue
        e = d.experiment
        unused = tuple(s for s in e.estimate_x0 if s not in d.config.state_names)
        if unused:
            by_states.setdefault(unused, []).append(e.name)
    out = []
    for unused, names in by_states.items():
        which = ", ".join(unused)
        out.append(
            f"experiment{'s' if len(names) > 1 else ''} {', '.join(names)}: {which} (in x0) "
            f"{'is' if len(unused) == 1 else 'are'} not estimated: the log starts with the piston at rest, a "
            f"window with only the pressures as states, and each slide from rest starts at its logged position "
            f"(the report's 'Initial states used' lists the first window's states); leave {which} out of x0, "
            f'or give windows = "none" to simulate the whole log as one free experiment'
        )
    return out


#: The parameters each balance judges (a check is made when one of them is free).
_JUDGES = {Balance.FORCE: ("sigma", "F_c0"), Balance.STRIBECK: ("F_s0", "c_s"), Balance.LEAKAGE: LEAKAGE}


def _balance_warnings(
    checks: Sequence[BalanceCheck], pre: PreFit, est: Mapping[str, float], names: Sequence[str]
) -> list[str]:
    """The warning of fitted parameters that contradict the balances the logs measure (``checks``:
    all of them; pre-fit values are offered only for the balances that are a reference)."""
    units = model_parameter_units()
    bad = [c for c in checks if c.contradicts]
    if not bad:
        return []
    parts = [
        f"{c.balance.measured} the {c.samples} {c.balance.samples} misses the fitted values by "
        f"{c.amount(c.rms_fitted)} rms, the pre-fit's by {c.amount(c.rms_prefit)} ({c.ratio:.3g} times as much)"
        for c in bad
    ]

    def against(params: Sequence[str]) -> str:
        unfounded = {n for c in checks if not c.reference for n in _JUDGES[c.balance]}
        moved = [
            f"{n} {est[n]:.4g} {units[n]} (pre-fit {pre.values[n]:.4g}, {100 * (est[n] / pre.values[n] - 1):+.0f} %)"
            for n in params
            if n in names and n in pre.values and pre.values[n] != 0 and n not in unfounded
        ]
        return f". Fitted against pre-fit: {'; '.join(moved)}" if moved else ""

    head = (
        f"the fit contradicts what the logs measure without a valve model: {'; '.join(parts)} "
        f"(more than {BALANCE_RATIO:g} times)"
    )
    if {c.balance for c in bad} == {Balance.STRIBECK}:
        above = any(c.balance is Balance.FORCE for c in checks)  # checked there, and not contradicted
        return [
            head
            + against(("F_s0", "c_s"))
            + ". The Stribeck pair drifted along its correlation valley, which the responses barely see, to a "
            "law the low-speed force balance does not support"
            + ("; above that range the fitted sigma and F_c0 agree with it" if above else "")
            + ". Bound F_s0 and c_s to a physical range ([bounds]) or fix them at the pre-fit's values "
            "(identification guide, Limits)"
        ]
    # every friction and leakage estimate came through the same valve: name them all
    return [
        head
        + against(FRICTION + LEAKAGE)
        + ". The simulation fit bent friction and leakage to make up for a valve side of the model that "
        "does not match the rig (a spool overlap or edge tolerances the valve table lacks, hysteresis, a "
        "transport delay, a sagging supply pressure), all of them, whichever balance shows it. Use the "
        "pre-fit's friction and leakage values, which the measured forces and pressures support: copy them "
        "into the parameter file and remove them from free (identification guide, Limits)"
    ]


def _warnings(
    job: IdentificationJob,
    problem: Problem,
    outcome: object,
    est: dict,
    std: dict,
    ci: dict,
    corr: np.ndarray,
    vf: float,
    z: np.ndarray,
) -> tuple[list[str], tuple[str, ...]]:
    units = model_parameter_units()
    out = []
    if not outcome.converged:
        out.append(
            f"not converged: {outcome.message}; the estimates are the last iterate. Bound the "
            f"parameters the data determine poorly to a physical range ([bounds], e.g. F_s0 and c_s, "
            f"which otherwise may drift along their correlation valley), raise max_iter ([solver] or "
            f"--max-iter), improve [initial] values"
            + ("" if job.options.shooting is Shooting.MULTIPLE else ' or try shooting = "multiple"')
        )
    ident, flagged = identifiability_warnings(job.free, est, std, ci, corr)
    if not outcome.converged:  # the correlations of the last iterate's Jacobian: a hint, no more
        ident = [f"at the last iterate (not converged, so a hint only): {w}" for w in ident]
    out += ident
    for n in job.free:
        lo, hi = job.bounds[n]
        v = est[n]
        tol = 1e-9 * max(abs(v), 1e-300)
        if abs(v - lo) <= tol or abs(v - hi) <= tol:
            side = "lower" if abs(v - lo) <= tol else "upper"
            out.append(
                f"{n} ended at its {side} bound {v:.6g} {units[n]}: the best fit lies at or "
                f"beyond it and its interval ignores the bound; widen [bounds] if physical"
            )
    # friction beyond what the cylinder can push (supply pressure on the larger area) never holds a
    # rig: a parameter that drifted along a correlation valley (F_s0 with c_s fixed or unbounded)
    q = {n: est.get(n, float(getattr(job.params, n))) for n in ("F_c0", "F_s0")}
    F_max = float(job.params.p_S) * max(float(job.params.A_A), float(job.params.A_B))
    if any(n in job.free for n in q) and q["F_c0"] + q["F_s0"] > F_max:
        out.append(
            f"implausible friction: F_c0 + F_s0 = {q['F_c0'] + q['F_s0']:.4g} N exceeds the largest force the "
            f"cylinder can produce (p_S A = {F_max:.4g} N); the estimate drifted where the data do not "
            f"determine it: bound F_s0 and c_s to a physical range ([bounds]) or fit c_s with F_s0"
        )
    out += _data_warnings(problem)
    out += _unused_x0(problem)
    if vf > 2.0:
        out.append(
            f"the weighted residuals are {math.sqrt(vf):.2f} times the noise levels "
            f"(variance factor {vf:.3g}): the model does not explain the data down to the "
            f"noise (unmodelled dynamics, wrong fixed parameters, or noise levels too "
            f"small); the confidence intervals were widened by this factor, but "
            f"systematic errors are not random and may still bias the estimates"
        )
        # a clamped piston driven by its own logged (noisy) velocity: the pressures integrate that noise
        noisy_v = [e.name for e in job.experiments if e.kind is LogKind.PRESCRIBED_MOTION and "v" not in e.inputs]
        if noisy_v:
            out.append(
                f"experiment(s) {', '.join(noisy_v)}: the prescribed motion takes the logged velocity as "
                f"input, so its sensor noise drives the simulated pressures; if the piston is clamped, give "
                f'inputs = {{ x = "...", v = "0 m/s" }} in the experiment'
            )
    return out, flagged


def _data_warnings(problem: Problem) -> list[str]:
    """Noise estimates at their floor, and fitted positions started from one noisy logged sample."""
    out = []
    seen_floor: set[tuple[str, str]] = set()
    seen_x: set[str] = set()
    for d in problem.data:
        e = d.experiment
        for k, c in ((j, e.fit[row]) for j, row in enumerate(d.fit_rows)):
            if d.sigma_at_floor and d.sigma_at_floor[k] and (e.name, c) not in seen_floor:
                seen_floor.add((e.name, c))
                ch = channel_for(c)
                out.append(
                    f"experiment {e.name}: the noise of {c} estimated from the data is at its "
                    f"floor ({ch.to_log(d.sigma[k]):.3g} {ch.unit}): the channel is "
                    f"quantised or noiseless, so its residuals dominate the fit and the intervals mean little; "
                    f"state its noise level in [noise] (e.g. resolution / sqrt(12) for a quantised "
                    f"sensor)"
                )
        if d.multiple or d.at_rest or e.name in seen_x:
            continue  # every interval start is estimated / the motion of a slow window is the log's
        seen_x.add(e.name)  # the first window that simulates the motion
        for k, c in ((j, e.fit[row]) for j, row in enumerate(d.fit_rows)):
            ch = channel_for(c)
            s = ch.si_name
            # positions integrate the speed and never forget a start error (pressures and speeds
            # relax within milliseconds)
            if s not in ("x", "x2") or s not in d.config.state_names or s in e.initial_state:
                continue
            i = d.config.state_names.index(s)
            if i in d.est_idx or not d.sigma[k] > 0:
                continue
            first = d.window_index == 0
            where = "the first logged sample" if first else "the logged position at the start of a motion"
            # x0 reaches the log's first window only (a later slide starts at its logged position)
            fix = f'add "{s}" to x0 (estimate it) or leave {c} out of fit' if first else f"leave {c} out of fit"
            out.append(
                f"experiment {e.name}: {s} starts from {where} of {c}, which is "
                f"also fitted: noise ({ch.to_log(d.sigma[k]):.3g} {ch.unit}) in that start "
                f"then biases the estimates; {fix}"
            )
    return out


def _experiment_fits(problem: Problem, z: np.ndarray) -> tuple[tuple[ExperimentFit, ...], dict]:
    """Measured and simulated channels per experiment; a log cut into windows is stitched from
    its windows' simulations (each restarted at its rest)."""
    sims = problem.simulate(z)
    groups: dict[str, list[int]] = {}
    for k, d in enumerate(problem.data):
        groups.setdefault(d.experiment.name, []).append(k)
    fits = []
    pct: dict[str, dict[str, float]] = {}
    for name, ks in groups.items():
        d = problem.data[ks[0]]
        e = d.experiment
        nc = len(e.fit)
        Ymeas = np.vstack([e.log.si(channel_for(c).si_name) for c in e.fit])
        Ysim = np.empty_like(Ymeas)
        u = np.empty(e.n)
        for k in ks:
            dk = problem.data[k]
            a, b = dk.window
            u[a:b] = dk.W[dk.config.input_index("u")]
            for j, row in enumerate(dk.fit_rows):
                Ysim[row, a:b] = sims[k][j]
            for row in set(range(nc)) - set(dk.fit_rows):
                # a rest window is driven by the logged motion: that is what it "simulates"
                si = channel_for(e.fit[row]).si_name
                Ysim[row, a:b] = dk.W[dk.config.input_index(si)] if si in dk.config.input_names else Ymeas[row, a:b]
        sig = {dk_row: None for dk_row in range(nc)}
        for k in ks:
            dk = problem.data[k]
            for j, row in enumerate(dk.fit_rows):
                if sig[row] is None:
                    sig[row] = (float(dk.sigma[j]), bool(dk.sigma_given[j]))
        meas = []
        simu = []
        fp = {}
        noise = {}
        for k, c in enumerate(e.fit):
            ch = channel_for(c)
            ym = ch.to_log(Ymeas[k])
            ys = ch.to_log(Ysim[k])
            meas.append(ym)
            simu.append(ys)
            fp[c] = nrmse_fit(ym, ys)
            sg, gv = sig[k] if sig[k] is not None else (math.nan, False)
            noise[c] = (float(ch.to_log(sg)), gv)
        pct[name] = fp
        x0 = problem.initial_state(d, z)
        fits.append(
            ExperimentFit(
                name=name,
                kind=e.kind,
                source=e.source,
                t=e.log.t,
                u=u,
                channels=e.fit,
                measured=np.array(meas),
                simulated=np.array(simu),
                noise=noise,
                fit_percent=fp,
                x0={s: float(v) for s, v in zip(d.config.state_names, x0, strict=True)},
                shooting=e.shooting,
                intervals=len(d.intervals),
                windows=len(ks),
            )
        )
    return tuple(fits), pct


# ---------------------------------------------------------------------- outputs
def write_outputs(
    result: FitResult,
    out_dir: str | os.PathLike[str] | OutputDir,
    *,
    job: IdentificationJob | None = None,
    force: bool = False,
    figures: Callable[[FitResult, Path], Sequence[Path]] | None = None,
) -> Path:
    """Write ``params.json``, ``params.toml`` (+ its valve CSV), ``report.md`` and figures.

    The directory is built aside and published whole (:func:`pgnn_casadi.files.output_dir`), so a
    failure (or a refusal) leaves an earlier ``out_dir`` untouched.

    Parameters
    ----------
    result
        The fit.
    out_dir
        Output directory (must be empty or new unless ``force``), or an open
        :class:`~pgnn_casadi.files.OutputDir` of the caller (which then publishes it).
    job
        The job (adds the model description to the report).
    force
        Replace an existing ``out_dir``.
    figures
        ``figures(result, directory) -> paths`` writing PNGs (e.g.
        :func:`pgnn_casadi.plots.plot_fit`); none when ``None``.

    Returns
    -------
    Path
        The output directory.

    Raises
    ------
    OutputExistsError
        If ``out_dir`` exists and is not empty and ``force`` is false.
    """
    with output_dir(out_dir, force=force) as tmp:
        (tmp / "params.json").write_text(result.json_text(), encoding="utf-8")
        header = (
            f"Identified by pgnn-casadi from {result.job_source or 'a job built in code'}"
            f"\nfree: {', '.join(result.names)}; converged: {result.converged}"
        )
        write_parameter_file(result.params, tmp / "params.toml", header=header)
        names = [p.name for p in figures(result, tmp)] if figures is not None else []
        (tmp / "report.md").write_text(report_markdown(result, job=job, figures=names), encoding="utf-8")
    return out_dir.target if isinstance(out_dir, OutputDir) else Path(out_dir)
