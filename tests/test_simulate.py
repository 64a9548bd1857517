"""The simulator: agreement with scipy (check 5), physical sanity (check 3), RK4/mapaccum plumbing.

* Check 5: a 2 s free-cylinder step (14 % from rest at x = -100 mm) with the DEFAULT
  SimulationSettings agrees with scipy ``solve_ivp`` (Radau, rtol 1e-9, exact Jacobian from CasADi)
  on the same right-hand side to 0.5 % of each channel's range at every log sample.
* Check 3: steady free velocity = edge flow / area; compressibility under prescribed motion with a
  closed valve and no leakage, p - p0 = beta ln(V0/V); internal leakage of a blocked piston
  equalises the pressures exponentially, conserving V_A p_A + V_B p_B; monotone step responses.
* Plumbing: the sample step is ``substeps`` classical RK4 steps (checked against an RK4 written
  here), the horizon composes them, the closed loop equals a Python loop with an independent PI.
* Integrators: every :class:`Integrator` converges at its order; ETDRK4 is RK4 where no state is
  exponential and exact on a linear decay; the Rosenbrock methods are L-stable; against Radau on
  the step, the closed loop and a stiff blocked piston at the stroke end, RK4 and ETDRK4 at the
  default step stay within 0.5 % of range where they are claimed to; at the stroke end with an
  open valve ETDRK4 and RK4 with the default error control (refined three times) rest at the stop
  at the default step, RK4 with fixed steps or the unrefined error control does not (strict xfail).
"""

from __future__ import annotations

import math
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest
from _by_hand import sample_by_hand
from scipy.integrate import solve_ivp

from pgnn_casadi.errors import ConfigurationError
from pgnn_casadi.plant import BAR, FreeCylinder, ParameterSet, PrescribedMotion, Process, paper_parameters
from pgnn_casadi.sim import (
    FORCE_PI_GAINS,
    EmbeddedPair,
    ErrorControl,
    Integrator,
    SimulationSettings,
    Simulator,
    evaluate,
    force_pi_controller,
    state_scale,
)
from pgnn_casadi.sim._integrators import _phi, embedded_step, one_step

FS = 1000.0


def _no_leakage(cfg: FreeCylinder | PrescribedMotion) -> np.ndarray:
    p = cfg.p_nominal()
    p[[8, 9]] = 0.0  # C_i, C_e (order of MODEL_PARAMETERS)
    return p


def _free_inputs(n: int, u: float) -> np.ndarray:
    return np.column_stack([np.full(n, float(u)), np.zeros(n)])


def _sample(sim: Simulator, x: np.ndarray, w: np.ndarray, p: np.ndarray) -> np.ndarray:
    """One output sample as the settings say, written out (:func:`_by_hand.sample_by_hand`)."""
    return sample_by_hand(sim, x, w, p)


# ------------------------------------------------------------------------------ check 5
def _radau(rhs: ca.Function, x0: np.ndarray, w: np.ndarray, p: np.ndarray, t_end: float, t_eval, atol) -> np.ndarray:
    """scipy Radau, rtol 1e-9, exact Jacobian from CasADi, inputs ``w`` held; states at ``t_eval``."""
    x = ca.SX.sym("x", x0.size)
    f = rhs(x, ca.DM(w), p)
    F = ca.Function("rhs_and_jac", [x], [f, ca.jacobian(f, x)], ["x"], ["xdot", "J"])
    sol = solve_ivp(
        lambda _t, y: np.array(F(y)[0]).ravel(),
        (0.0, t_end),
        x0,
        method="Radau",
        rtol=1e-9,
        atol=atol,
        jac=lambda _t, y: np.array(F(y)[1]),
        t_eval=t_eval,
    )
    assert sol.status == 0, sol.message
    return sol.y


@pytest.fixture(scope="module")
def free_step_reference(free_paper: FreeCylinder) -> dict[str, np.ndarray]:
    """2 s step to 14 % from rest at x = -100 mm, Radau (rtol 1e-9)."""
    cfg = free_paper
    n = 2000
    t_eval = np.arange(n) / FS
    y = _radau(cfg.rhs, cfg.state(x=-0.10), np.array([14.0, 0.0]), cfg.p_nominal(), t_eval[-1], t_eval, _FREE_ATOL)
    ref = {"x": y[0], "v": y[1], "pA": y[2], "pB": y[3]}
    ref["F"] = ref["pA"] * cfg.params.A_A - ref["pB"] * cfg.params.A_B
    return ref


_FREE_ATOL = [1e-10, 1e-10, 1e-3, 1e-3]


@pytest.mark.parametrize("method", [Integrator.RK4, Integrator.ETDRK4])
def test_agrees_with_scipy_radau(
    free_sim: Simulator, free_step_reference: dict[str, np.ndarray], method: Integrator
) -> None:
    """2 s step to 14 % from rest at x = -100 mm, default settings (RK4; and ETDRK4 at the default
    step) vs Radau (rtol 1e-9): every channel within 0.5 % of its range."""
    cfg = free_sim.config
    assert free_sim.settings == SimulationSettings()  # the defaults, as the check demands
    sim = free_sim if method is Integrator.RK4 else Simulator(cfg, SimulationSettings(integrator=method))
    tr = sim.run(_free_inputs(2000, 14.0), x0=cfg.state(x=-0.10))
    ref = free_step_reference
    errors = {}
    for name, r in ref.items():
        err = np.abs(tr.si(name) - r).max() / np.ptp(r)
        errors[name] = float(err)
        assert err <= 5e-3, f"{name}: max error {err:.3%} of its range"
    assert ref["x"][-1] - ref["x"][0] > 0.1  # the piston really travelled (>100 mm)
    print(f"{method.name}: max error / range vs Radau: {errors}")


def test_readme_step_from_the_retracted_end_agrees_with_scipy_radau(free_sim: Simulator) -> None:
    """The README's first command (14 % from rest at x = -150 mm, 1 s) with the default settings vs
    Radau (rtol 1e-9): every channel within 0.5 % of its range; the unrefined error control
    (``refine=0``, the default before 2026-12-16) is more than 1 % of pA's and F's range off
    (1.95 % and 2.9 % measured: the break-away from rest under-resolved)."""
    cfg = free_sim.config
    assert free_sim.settings == SimulationSettings()
    n = 1000
    t = np.arange(n) / FS
    y = _radau(cfg.rhs, cfg.state(x=-0.15), np.array([14.0, 0.0]), cfg.p_nominal(), t[-1], t, _FREE_ATOL)
    ref = {"v": y[1], "pA": y[2], "F": y[2] * cfg.params.A_A - y[3] * cfg.params.A_B}
    unrefined = Simulator(cfg, SimulationSettings(error_control=ErrorControl(refine=0)))
    errors = {}
    for label, sim in (("default", free_sim), ("refine=0", unrefined)):
        tr = sim.run(_free_inputs(n, 14.0), x0=cfg.state(x=-0.15))
        errors[label] = {k: float(np.abs(tr.si(k) - r).max() / np.ptp(r)) for k, r in ref.items()}
    print(f"README step from x = -150 mm, max error / range vs Radau: {errors}")
    assert max(errors["default"].values()) <= 5e-3, errors
    assert min(errors["refine=0"]["pA"], errors["refine=0"]["F"]) > 1e-2, errors


_CL_F_REF = np.concatenate([np.full(15, 1e5), np.full(45, 3000.0)])  # the closed-loop case of the plumbing tests


@pytest.fixture(scope="module")
def closed_loop_reference(process_orifice: Process) -> np.ndarray:
    """The force PI around Radau (rtol 1e-9), control period by control period: outputs per sample."""
    cfg = process_orifice
    g = FORCE_PI_GAINS
    p = cfg.p_nominal()
    iF = cfg.output_index("F")
    x, integ, ref = cfg.default_state(), 0.0, []
    for F_ref in _CL_F_REF:
        e = F_ref - float(cfg.output(x, [0.0], p)[iF])
        v = g.kp * e + g.ki * integ
        u = min(max(v, g.u_min), g.u_max)
        if not ((v >= g.u_max and e > 0) or (v <= g.u_min and e < 0)):
            integ += g.Ts * e
        y = _radau(cfg.rhs, x, np.array([u]), p, 4 / FS, np.arange(5) / FS, [1e-10, 1e-10, 1e-3, 1e-3, 1e-6])
        ref.extend(np.array(cfg.output(y[:, j], [u], p)).ravel() for j in range(4))
        x = y[:, 4]
    return np.array(ref)


_CAVITATION = (
    "known limit of the fixed step: when the saturated PI reverses the valve at 0.22 m/s chamber A "
    "cavitates (p_A ~ 100 Pa, the outflow fade); both methods are ~1 % of p_A's and F's range off "
    "there at a fixed 0.125 ms; at 62.5 us ETDRK4 is within 0.004 %, RK4 within 0.4 %; "
    "ErrorControl(refine=2) refines the steps there"
)


@pytest.mark.parametrize(
    ("method", "max_step", "error_control"),
    [
        (Integrator.RK4, 1.25e-4, ErrorControl()),  # the default: refined three times
        (Integrator.RK4, 1.25e-4, ErrorControl(refine=2)),
        (Integrator.ETDRK4, 1.25e-4, ErrorControl(refine=2)),
        pytest.param(Integrator.RK4, 1.25e-4, None, marks=pytest.mark.xfail(strict=True, reason=_CAVITATION)),
        pytest.param(Integrator.ETDRK4, 1.25e-4, None, marks=pytest.mark.xfail(strict=True, reason=_CAVITATION)),
        (Integrator.RK4, 6.25e-5, None),
        (Integrator.ETDRK4, 6.25e-5, None),
    ],
)
def test_closed_loop_agrees_with_scipy_radau(
    process_orifice: Process,
    closed_loop_reference: np.ndarray,
    method: Integrator,
    max_step: float,
    error_control: ErrorControl | None,
) -> None:
    """The force PI on the process (the closed-loop case below: 100 kN saturating the valve, then 3 kN)
    against the same PI around Radau (rtol 1e-9): v, pA and F within 0.5 % of their range with the
    default error control (refined three times, steps down to 0.24 us where the estimate asks for
    them), refined twice (``ErrorControl(refine=2)``, down to 1.95 us) and with fixed steps of
    62.5 us; not with fixed steps of 0.125 ms."""
    cfg = process_orifice
    sim = Simulator(cfg, SimulationSettings(integrator=method, max_step=max_step, error_control=error_control))
    tr = sim.run_closed_loop(force_pi_controller(), _CL_F_REF[:, None], x0=cfg.default_state())
    errors = {}
    for name in ("v", "pA", "F"):
        r = closed_loop_reference[:, cfg.output_index(name)]
        errors[name] = float(np.abs(tr.si(name) - r).max() / np.ptp(r))
    print(f"{method.name} at {max_step:g} s, {error_control}: closed loop, max error / range vs Radau: {errors}")
    assert max(errors.values()) <= 5e-3, errors


# ------------------------------------------------------------------------------ check 3
@pytest.mark.parametrize("u", [5.0, 14.0, 30.0, -14.0])
def test_steady_velocity_is_edge_flow_over_area(free_sim: Simulator, u: float) -> None:
    """Without leakage: v = Q_A/A_A = Q_B/A_B at the steady chamber pressures (within 0.5 %)."""
    cfg = free_sim.config
    ps = cfg.params
    X, _ = free_sim.run_arrays(_free_inputs(800, u), x0=cfg.state(x=-0.15 if u > 0 else 0.15), p=_no_leakage(cfg))
    x, v, pA, pB = X[-1]
    assert abs(x) < 0.15 and abs(X[-50, 1] - v) < 1e-6 * abs(v)  # steady, away from the stops
    edge = ps.valve.edge_flow_function()
    if u > 0:  # P->A, B->T
        Q_A, Q_B = float(edge(u, ps.p_S - pA)), float(edge(u, pB - ps.p_T))
    else:  # P->B, A->T; flows counted into A and out of B
        Q_A, Q_B = -float(edge(-u, pA - ps.p_T)), -float(edge(-u, ps.p_S - pB))
    assert v == pytest.approx(Q_A / ps.A_A, rel=5e-3)
    assert v == pytest.approx(Q_B / ps.A_B, rel=5e-3)
    assert np.sign(v) == np.sign(u)
    print(
        f"u = {u:g} %: v = {v * 1e3:.3f} mm/s, Q_A/A_A deviates {v / (Q_A / ps.A_A) - 1:.2e}, "
        f"Q_B/A_B {v / (Q_B / ps.A_B) - 1:.2e}"
    )


def test_steady_velocity_with_leakage(free_sim: Simulator) -> None:
    """Paper leakage (C_i = 0.006 L/min/bar): Eq. 4 at steady state, A_A v = Q_A - C_i (p_A - p_B)."""
    cfg = free_sim.config
    ps = cfg.params
    X, _ = free_sim.run_arrays(_free_inputs(800, 14.0), x0=cfg.state(x=-0.15))
    _, v, pA, pB = X[-1]
    edge = ps.valve.edge_flow_function()
    Q_A, Q_B = float(edge(14.0, ps.p_S - pA)), float(edge(14.0, pB - ps.p_T))
    Q_i = ps.C_i * (pA - pB)
    assert v == pytest.approx((Q_A - Q_i) / ps.A_A, rel=5e-3)
    assert v == pytest.approx((Q_B - Q_i + ps.C_e * pB) / ps.A_B, rel=5e-3)
    print(
        f"with leakage: v = {v * 1e3:.3f} mm/s vs (Q_A - Q_i)/A_A: {v * ps.A_A / (Q_A - Q_i) - 1:.2e}"
        f" (plain Q_A/A_A would be off by {v * ps.A_A / Q_A - 1:.2%})"
    )


def _compressibility_run(sim: Simulator) -> tuple[np.ndarray, np.ndarray, float]:
    """Closed valve, C_i = C_e = 0, x(t) = 50 mm +- 0.15 mm at 5 Hz; returns (X, ref, swing).

    The inputs are held over each sample, so x is given as the mid-position (x_k + x_{k+1})/2 and v
    as the secant (x_{k+1} - x_k)/dt: then each sample's pressure increment is the midpoint rule
    (in x) of the exact integral, exact to a relative O((dV/V)^2) ~ 1e-10 per sample.
    """
    cfg = sim.config
    ps = cfg.params
    n = 400
    t = np.arange(n + 1) / FS
    xs = 0.05 + 1.5e-4 * np.sin(2 * np.pi * 5.0 * t)
    W = np.column_stack([np.zeros(n), 0.5 * (xs[:-1] + xs[1:]), np.diff(xs) * FS])
    p0 = 30e5
    X, _ = sim.run_arrays(W, x0=[p0, p0], p=_no_leakage(cfg))
    V_A = ps.V_A0 + ps.A_A * xs[:n]
    V_B = ps.V_B0 - ps.A_B * xs[:n]
    ref = np.column_stack([p0 + ps.beta * np.log(V_A[0] / V_A), p0 + ps.beta * np.log(V_B[0] / V_B)])
    return X, ref, float(np.ptp(ref[:, 0]))


def test_compressibility_under_prescribed_motion(prescribed_orifice_sim: Simulator) -> None:
    """Closed valve, C_i = C_e = 0: p - p0 = beta ln(V0 / V) for both chambers along x(t)."""
    X, ref, swing = _compressibility_run(prescribed_orifice_sim)
    assert swing > 15e5
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-6 * swing)


def test_compressibility_with_shipped_table(prescribed_sim: Simulator) -> None:
    """The same with the shipped table; its u = 0 row is zero but the spline passes ~4e-13 m^3/s
    there (see test_valve.py), a drift of ~9 Pa/s in a sealed 0.28 L chamber: 1e-5 of the swing."""
    X, ref, swing = _compressibility_run(prescribed_sim)
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-5 * swing)


def test_internal_leakage_of_blocked_piston(prescribed_orifice_sim: Simulator) -> None:
    """Closed valve, blocked piston: V_A/beta dp_A = -C_i dp dt, V_B/beta dp_B = +C_i dp dt, so
    p_A - p_B decays as exp(-C_i beta (1/V_A + 1/V_B) t) and V_A p_A + V_B p_B is conserved."""
    cfg = prescribed_orifice_sim.config
    ps = cfg.params
    n = 200
    t = np.arange(n) / FS
    rate = ps.C_i * ps.beta * (1 / ps.V_A0 + 1 / ps.V_B0)
    ec = prescribed_orifice_sim.settings.error_control
    assert ec is not None  # the default: one Merson step per sample where its estimate allows
    fixed = Simulator(cfg, SimulationSettings(error_control=None))
    for sim, rtol, atol in (
        (fixed, 1e-9, 0.0),  # RK4 at 0.125 ms
        # the error control's guarantee: at most tolerance x 1e6 Pa per accepted sample and state
        (prescribed_orifice_sim, 1e-9, n * ec.tolerance * 1e6),
    ):
        X, _ = sim.run_arrays(np.zeros((n, 3)), x0=[40e5, 10e5])
        dp = X[:, 0] - X[:, 1]
        np.testing.assert_allclose(dp, 30e5 * np.exp(-rate * t), rtol=rtol, atol=atol)
        mass = ps.V_A0 * X[:, 0] + ps.V_B0 * X[:, 1]
        np.testing.assert_allclose(mass, mass[0], rtol=1e-12)
        assert dp[-1] < 0.05 * dp[0]  # tau = 48 ms: leakage clearly visible on a blocked piston


@pytest.mark.parametrize("u", [14.0, -14.0])
def test_step_from_rest_moves_monotonically(free_sim: Simulator, u: float) -> None:
    cfg = free_sim.config
    X, _ = free_sim.run_arrays(_free_inputs(1000, u), x0=cfg.state(x=-0.1 if u > 0 else 0.1))
    s = np.sign(u)
    assert np.all(s * np.diff(X[:, 0]) >= 0)  # position never goes back
    assert np.all(s * X[:, 1] >= 0)  # velocity never reverses
    assert s * (X[-1, 0] - X[0, 0]) > 0.04


@pytest.mark.parametrize("u", [5.0, -5.0])
def test_blocked_piston_pressure_build_up_is_monotone(prescribed_sim: Simulator, u: float) -> None:
    """Blocked piston (x = 0, v = 0), valve step from 5 bar in both chambers.

    The fed chamber rises monotonically towards p_S. Without leakage the drained chamber falls
    monotonically to p_T; with the paper's internal leakage it dips and settles where the leak
    C_i (p_A - p_B) equals the flow through both open edges.
    """
    cfg = prescribed_sim.config
    ps = cfg.params
    W = np.column_stack([np.full(300, u), np.zeros((300, 2))])
    i_fed, i_drained = (0, 1) if u > 0 else (1, 0)
    tol = 1e-3  # Pa: round-off once a pressure has settled at p_S or p_T
    X, _ = prescribed_sim.run_arrays(W, x0=cfg.state(), p=_no_leakage(cfg))
    fed, drained = X[:, i_fed], X[:, i_drained]
    assert np.all(np.diff(fed) >= -tol) and np.all(np.diff(drained) <= tol)
    assert np.all(fed <= ps.p_S) and np.all(drained >= ps.p_T)
    assert fed[-1] > ps.p_S - 0.1 * BAR and drained[-1] < ps.p_T + 0.1 * BAR

    X, _ = prescribed_sim.run_arrays(W, x0=cfg.state())
    fed, drained = X[:, i_fed], X[:, i_drained]
    assert np.all(np.diff(fed) >= -tol) and np.all(fed <= ps.p_S)
    leak = ps.C_i * abs(X[-1, 0] - X[-1, 1])
    edge = ps.valve.edge_flow_function()
    a = abs(u)
    assert float(edge(a, ps.p_S - fed[-1])) == pytest.approx(leak, rel=5e-3)
    assert float(edge(a, drained[-1] - ps.p_T)) == pytest.approx(leak, rel=5e-3)


def test_pressures_never_negative_while_cavitating(prescribed_sim: Simulator) -> None:
    """Extending with the valve closed empties chamber A: the fade keeps p_A >= 0 (no negative
    absolute pressure) and it does reach the cavitation band."""
    n = 100
    W = np.column_stack([np.zeros(n), 0.005 * np.arange(n) / FS, np.full(n, 0.005)])
    X, _ = prescribed_sim.run_arrays(W)
    assert X[:, 0].min() >= 0.0
    assert X[:, 0].min() < prescribed_sim.config.options.p_cavitation


def test_end_stop_holds_the_piston_fine_step(free_paper: FreeCylinder) -> None:
    """Driven into the +170 mm stop at 30 %: at rest there, p_A -> p_S, p_B -> p_T (fine step)."""
    sim = Simulator(free_paper, SimulationSettings(fs=8000.0, max_step=1.25e-5))
    X, _ = sim.run_arrays(_free_inputs(2400, 30.0), x0=free_paper.state(x=0.16))
    _assert_resting_at_stop(X[-1], free_paper.params)


_RK4_STROKE_END = (
    "known limit of fixed RK4: with a fixed 0.125 ms step the rod chamber's pressure mode at the stroke "
    "end (V_B ~ 4 cm^3, open B->T edge: time constant ~7 us) is unstable; the simulation settles "
    "into a limit cycle (v sampled at 6-8 mm/s, p_B ~ 17.6 bar) instead of rest at p_T; ETDRK4 is stable "
    "there, and so is RK4 with the default ErrorControl (refined three times) or refine=2; "
    "not the unrefined ErrorControl(refine=0), which takes the same fixed sub-steps where it rejects"
)


@pytest.mark.parametrize(
    ("method", "error_control"),
    [
        (Integrator.RK4, ErrorControl()),  # the default: refined three times
        (Integrator.RK4, ErrorControl(refine=2)),
        (Integrator.ETDRK4, ErrorControl()),
        pytest.param(
            Integrator.RK4, ErrorControl(refine=0), marks=pytest.mark.xfail(strict=True, reason=_RK4_STROKE_END)
        ),
        pytest.param(Integrator.RK4, None, marks=pytest.mark.xfail(strict=True, reason=_RK4_STROKE_END)),
        (Integrator.ETDRK4, None),
    ],
)
def test_end_stop_holds_the_piston_default_step(
    free_sim: Simulator, method: Integrator, error_control: ErrorControl | None
) -> None:
    """Into the +170 mm stop at 30 % with the default 0.125 ms step: RK4 with the default error
    control (refined three times) or refined twice, and ETDRK4 (with or without error control) rest
    at the stop; RK4 with the unrefined error control (``refine=0``) or fixed steps does not."""
    st = SimulationSettings(integrator=method, error_control=error_control)
    sim = free_sim if st == free_sim.settings else Simulator(free_sim.config, st)
    X, _ = sim.run_arrays(_free_inputs(300, 30.0), x0=free_sim.config.state(x=0.16))
    _assert_resting_at_stop(X[-1], free_sim.config.params)


def test_stiff_blocked_piston_at_the_stroke_end_agrees_with_radau(prescribed_paper: PrescribedMotion) -> None:
    """Piston blocked at x = 165 mm (V_B ~ 7 cm^3), valve +-20 %: the rod chamber's own time constant
    is micro-seconds. ETDRK4 at the default step stays within 0.5 % of each pressure's range of
    Radau (rtol 1e-9, per sample); RK4 is reported beside it (several % on p_B)."""
    cfg = prescribed_paper
    n = 300
    u = np.where(np.arange(n) < 150, 20.0, -20.0)
    W = np.column_stack([u, np.full(n, 0.165), np.zeros(n)])
    p = cfg.p_nominal()
    x, ref = cfg.state(), [cfg.state()]
    for k in range(n - 1):
        x = _radau(cfg.rhs, x, W[k], p, 1 / FS, [1 / FS], [1e-3, 1e-3])[:, -1]
        ref.append(x)
    ref = np.array(ref)
    errors = {}
    for method in (Integrator.RK4, Integrator.ETDRK4):
        X, _ = Simulator(cfg, SimulationSettings(integrator=method)).run_arrays(W, x0=cfg.state())
        errors[method.name] = (np.abs(X - ref).max(axis=0) / np.ptp(ref, axis=0)).tolist()
    print(f"blocked piston at the stroke end, max error / range (pA, pB) vs Radau: {errors}")
    assert max(errors["ETDRK4"]) <= 5e-3, errors


def _assert_resting_at_stop(x_end: np.ndarray, ps: ParameterSet) -> None:
    x, v, pA, pB = x_end
    assert 0.17 <= x <= 0.171  # penetration p_S A_A / k_stop = 0.14 mm
    assert abs(v) < 1e-4
    assert pA > ps.p_S - BAR and pB < ps.p_T + BAR


# ------------------------------------------------------------------------------ plumbing
def _rk4_numpy(f, x: np.ndarray, w: np.ndarray, p: np.ndarray, h: float, n: int) -> np.ndarray:
    def F(z: np.ndarray) -> np.ndarray:
        return np.array(f(z, w, p)).ravel()

    for _ in range(n):
        k1 = F(x)
        k2 = F(x + h / 2 * k1)
        k3 = F(x + h / 2 * k2)
        k4 = F(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_sample_step_is_substeps_of_classical_rk4(free_sim: Simulator) -> None:
    cfg = free_sim.config
    st = free_sim.settings
    assert st.substeps == 8 and st.dt == 1e-3
    p = cfg.p_nominal()
    for x0, w in (([-0.05, 0.03, 30e5, 12e5], [20.0, 500.0]), ([0.1, -0.2, 8e5, 40e5], [-50.0, 0.0])):
        ours = _rk4_numpy(cfg.rhs, np.array(x0), np.array(w), p, st.dt / st.substeps, st.substeps)
        np.testing.assert_allclose(np.array(free_sim.step(x0, w, p)).ravel(), ours, rtol=1e-12)
    assert free_sim.step.name() == "sample_step"
    assert free_sim.step.name_in() == ["x", "w", "p"] and free_sim.step.name_out() == ["x_next"]


@pytest.mark.parametrize("method", [Integrator.RK4, Integrator.ETDRK4])
def test_horizon_composes_sample_steps(free_sim: Simulator, rng: np.random.Generator, method: Integrator) -> None:
    cfg = free_sim.config
    if method is not Integrator.RK4:
        free_sim = Simulator(cfg, SimulationSettings(integrator=method))
    n = 30
    W = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-500, 500, n)])
    x0 = cfg.state(x=0.02, pA=20e5, pB=15e5)
    p = cfg.p_nominal()
    H = free_sim.horizon(n)
    assert H.name() == "simulate" and H.name_out() == ["X", "Y", "x_end"]
    X, Y, x_end = (np.array(a) for a in H(x0, W.T, p))
    xk = x0
    for k in range(n):
        np.testing.assert_allclose(X[:, k], xk, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Y[:, k], np.array(cfg.output(xk, W[k], p)).ravel(), rtol=1e-12, atol=1e-12)
        xk = _sample(free_sim, xk, W[k], p)
    np.testing.assert_allclose(x_end.ravel(), xk, rtol=1e-12)


def test_run_returns_a_trajectory_in_log_units(free_sim: Simulator) -> None:
    cfg = free_sim.config
    tr = free_sim.run({"u": np.full(50, 10.0)}, x0=cfg.state(x=-0.1), t0=1.0, metadata={"experiment": "unit test"})
    np.testing.assert_allclose(tr.t, 1.0 + np.arange(50) / FS, rtol=0, atol=1e-12)
    assert tr.columns == ("x_mm", "v_mm_s", "pA_bar", "pB_bar", "u_pct", "F_N", "F_ext_N")
    assert tr["x_mm"][0] == pytest.approx(-100.0) and tr["pA_bar"][0] == pytest.approx(5.0)
    assert np.all(tr["F_ext_N"] == 0.0)  # inputs missing from the dict are 0
    F = tr.si("pA") * cfg.params.A_A - tr.si("pB") * cfg.params.A_B
    np.testing.assert_allclose(tr["F_N"], F, rtol=1e-12)
    assert tr.metadata["config"] == "free" and tr.metadata["experiment"] == "unit test"
    with pytest.raises(ValueError):
        tr["x_mm"][0] = 1.0  # frozen value


def test_bad_simulation_requests_are_refused(free_sim: Simulator) -> None:
    with pytest.raises(ConfigurationError, match=r"unknown input.*v_ref.*inputs: u, F_ext"):
        free_sim.run({"v_ref": np.zeros(5)})
    with pytest.raises(ConfigurationError, match="2 columns"):
        free_sim.run(np.zeros((5, 3)))
    with pytest.raises(ConfigurationError, match="4 entries"):
        free_sim.run(np.zeros((5, 2)), x0=np.zeros(3))
    with pytest.raises(ConfigurationError, match="fs must be positive"):
        SimulationSettings(fs=0.0)
    with pytest.raises(ConfigurationError, match="integrator must be an Integrator"):
        SimulationSettings(integrator="etdrk4")  # type: ignore[arg-type]


def test_closed_loop_equals_python_loop_with_independent_pi(process_orifice: Process) -> None:
    """run_closed_loop with the force PI = a Python loop over sample_step with a PI written here."""
    sim = Simulator(process_orifice)
    ctrl = force_pi_controller()
    g = FORCE_PI_GAINS
    assert ctrl.period == 4 and (g.kp, g.ki, g.Ts) == (1.5e-3, 0.05, 0.004)
    n_periods = 60
    F_ref = np.concatenate([np.full(15, 1e5), np.full(45, 3000.0)])  # 100 kN: saturates the valve
    x0 = process_orifice.default_state()
    tr = sim.run_closed_loop(ctrl, F_ref[:, None], x0=x0, reference_channels={"F_ref": np.repeat(F_ref, 4)})
    p = process_orifice.p_nominal()
    iF = process_orifice.output_names.index("F")
    x, integ, F_log, u_log, ufb_log = x0.copy(), 0.0, [], [], []
    for k in range(n_periods):
        e = F_ref[k] - float(process_orifice.output(x, [0.0], p)[iF])
        v = g.kp * e + g.ki * integ
        u = min(max(v, g.u_min), g.u_max)
        if not ((v >= g.u_max and e > 0) or (v <= g.u_min and e < 0)):
            integ += g.Ts * e
        for _ in range(4):
            F_log.append(float(process_orifice.output(x, [u], p)[iF]))
            u_log.append(u)
            ufb_log.append(u)
            x = _sample(sim, x, np.array([u]), p)
    np.testing.assert_allclose(tr["F_N"], F_log, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(tr["u_pct"], u_log, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr["u_fb_pct"], ufb_log, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr["F_ref_N"], np.repeat(F_ref, 4))
    assert max(u_log) == g.u_max and min(u_log) < 0  # saturation and anti-windup exercised


# ------------------------------------------------------------------------------ integrators
def _van_der_pol() -> tuple[ca.Function, ca.SX]:
    x = ca.SX.sym("x", 2)
    xdot = ca.vertcat(x[1], -x[0] - 0.5 * (x[0] ** 2 - 1) * x[1])
    return ca.Function("vdp", [x, ca.SX.sym("w", 0), ca.SX.sym("p", 0)], [xdot]), x


def _integrate(method: Integrator, n: int, exponential: tuple[int, ...] = ()) -> np.ndarray:
    f, x = _van_der_pol()
    none = ca.SX(0, 1)
    step = ca.Function("step", [x], [one_step(method, f, x, none, none, 1.0 / n, exponential=exponential)])
    xs = np.array([2.0, 0.0])
    for _ in range(n):
        xs = np.array(step(xs)).ravel()
    return xs


@pytest.mark.parametrize("method", list(Integrator))
def test_each_integrator_converges_at_its_order(method: Integrator) -> None:
    """Van der Pol (mu = 0.5) over 1 s: the error falls as h^order (observed order within 0.15)."""
    ref = _integrate(Integrator.RK4, 4096)
    exp = (1,) if method is Integrator.ETDRK4 else ()  # a non-zero L: the exponential path is exercised
    errs = [np.linalg.norm(_integrate(method, n, exp) - ref) for n in (40, 80, 160)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - method.order) < 0.15), (method, orders)


def test_etdrk4_is_rk4_without_exponential_states(free_sim: Simulator) -> None:
    cfg = free_sim.config
    x, w, p = ca.SX.sym("x", cfg.nx), ca.SX.sym("w", cfg.nw), ca.SX.sym("p", cfg.rhs.size1_in(2))
    both = ca.Function(
        "both", [x, w, p], [one_step(m, cfg.rhs, x, w, p, 1.25e-4) for m in (Integrator.RK4, Integrator.ETDRK4)]
    )
    for x0, w0 in (([-0.05, 0.03, 30e5, 12e5], [20.0, 500.0]), ([0.1, -0.2, 8e5, 40e5], [-50.0, 0.0])):
        a, b = both(x0, w0, cfg.p_nominal())
        np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-13)


@pytest.mark.parametrize("z", [-1e-6, -0.05, -1.0, -20.0, -1e4, 0.5])
def test_etdrk4_is_exact_on_a_linear_decay(z: float) -> None:
    """``x' = lambda (x - 1)`` with lambda the exponential state's own rate: one step is exact for
    any ``z = h lambda`` (RK4 is unstable below -2.79)."""
    x = ca.SX.sym("x")
    f = ca.Function("f", [x, ca.SX.sym("w", 0), ca.SX.sym("p", 0)], [z * (x - 1.0)])
    none = ca.SX(0, 1)
    step = ca.Function("step", [x], [one_step(Integrator.ETDRK4, f, x, none, none, 1.0, exponential=[0])])
    assert float(step(0.0)) == pytest.approx(1.0 - np.exp(z), rel=1e-12, abs=1e-15)


def test_phi_functions_are_accurate_on_both_sides_of_the_switch() -> None:
    z = ca.SX.sym("z")
    phi = ca.Function("phi", [z], _phi(z, ca.exp(z), (1, 2, 3)))
    for v in (0.0, 1e-9, 0.05, 0.1 - 1e-12, 0.1 + 1e-12, -0.3, -7.0, 3.0):
        q = Fraction(v)  # the series in exact rational arithmetic (truncated after 60 terms: < 1e-30)
        series = [float(sum(q**j / math.factorial(j + k) for j in range(60))) for k in (1, 2, 3)]
        np.testing.assert_allclose([float(a) for a in phi(v)], series, rtol=1e-12)
    d = ca.Function("dphi", [z], [ca.jacobian(ca.vertcat(*_phi(z, ca.exp(z), (1, 2, 3))), z)])
    assert np.all(np.isfinite(np.array(d(0.0))))  # AD through the switch: no 0/0


@pytest.mark.parametrize("method", [Integrator.ROS2, Integrator.ROS34PW2])
def test_rosenbrock_methods_are_l_stable(method: Integrator) -> None:
    tab = method.tableau
    assert abs(tab.stability_function(-1e12)) < 1e-9
    y = np.linspace(0.0, 1e4, 2001)
    assert np.all(np.abs(tab.stability_function(1j * y)) <= 1.0 + 1e-12)  # A-stable: the imaginary axis
    assert np.all(np.abs(tab.stability_function(-np.logspace(-3, 8, 200))) <= 1.0)


def test_etdrk4_sample_step_has_exact_parameter_sensitivities(free_paper: FreeCylinder) -> None:
    """The identification differentiates ``Simulator.step`` with respect to ``p``: through ETDRK4 (its
    Jacobian diagonal, exp and phi switches) AD agrees with central differences."""
    sim = Simulator(free_paper, SimulationSettings(integrator=Integrator.ETDRK4))
    x, w, p = ca.SX.sym("x", free_paper.nx), ca.SX.sym("w", free_paper.nw), ca.SX.sym("p", free_paper.p_nominal().size)
    dstep = ca.Function("dstep", [x, w, p], [ca.jacobian(sim.step(x, w, p), p)])
    x0, w0, p0 = np.array([0.12, 0.05, 30e5, 2e5]), np.array([30.0, 0.0]), free_paper.p_nominal()
    J = np.array(dstep(x0, w0, p0))
    assert np.all(np.isfinite(J))
    for i in (3, 10):  # beta, F_c0 (order of MODEL_PARAMETERS)
        dp = np.zeros_like(p0)
        dp[i] = 1e-6 * p0[i]
        fd = (np.array(sim.step(x0, w0, p0 + dp)) - np.array(sim.step(x0, w0, p0 - dp))).ravel() / (2 * dp[i])
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-9 * np.abs(J[:, i]).max())


# ------------------------------------------------------------------------------ error control
def _embedded(pair: EmbeddedPair, n: int) -> tuple[np.ndarray, float]:
    """Van der Pol over 1 s in ``n`` steps of ``pair``: the end state and the first step's estimate."""
    f, x = _van_der_pol()
    none = ca.SX(0, 1)
    x1, err = embedded_step(pair, f, x, none, none, 1.0 / n)
    step = ca.Function("step", [x], [x1, ca.norm_inf(err)])
    xs, first = np.array([2.0, 0.0]), None
    for _ in range(n):
        out = step(xs)
        xs = np.array(out[0]).ravel()
        first = float(out[1]) if first is None else first
    return xs, first


@pytest.mark.parametrize("pair", list(EmbeddedPair))
def test_embedded_pairs_converge_at_their_order(pair: EmbeddedPair) -> None:
    """Van der Pol over 1 s: the propagated solution's error falls at least as h^order (Merson
    exactly as h^4; Dormand-Prince as about h^6.3 on this problem, its error constants being small),
    and the error estimate of one step falls at least as h^order."""
    ref = _integrate(Integrator.RK4, 8192)
    runs = [_embedded(pair, n) for n in (10, 20, 40)]
    errs = [np.linalg.norm(x - ref) for x, _ in runs]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > pair.order - 0.3), (pair, orders)
    est = np.log2(np.array([e for _, e in runs[:-1]]) / np.array([e for _, e in runs[1:]]))
    assert np.all(est > pair.order - 0.3), (pair, est)


_ERROR_CONTROL = ErrorControl()


def test_error_control_agrees_with_scipy_radau(free_sim: Simulator, free_step_reference: dict[str, np.ndarray]) -> None:
    """The 2 s free step of check 5 with error control (one Merson step per 1 ms sample where its
    estimate allows, the RK4 sub-steps elsewhere) vs Radau: every channel within 0.5 % of its range."""
    cfg = free_sim.config
    sim = Simulator(cfg, SimulationSettings(error_control=_ERROR_CONTROL))
    tr = sim.run(_free_inputs(2000, 14.0), x0=cfg.state(x=-0.10))
    errors = {}
    for name, r in free_step_reference.items():
        errors[name] = float(np.abs(tr.si(name) - r).max() / np.ptp(r))
    print(f"error control: max error / range vs Radau: {errors}")
    assert max(errors.values()) <= 5e-3, errors


def test_error_control_closed_loop_agrees_with_scipy_radau(
    process_orifice: Process, closed_loop_reference: np.ndarray
) -> None:
    """The closed-loop case (valve saturated, cavitation, then 3 kN) with error control over the
    62.5 us RK4 sub-steps: v, pA and F within 0.5 % of their range of Radau, like the sub-steps alone."""
    cfg = process_orifice
    sim = Simulator(cfg, SimulationSettings(max_step=6.25e-5, error_control=_ERROR_CONTROL))
    tr = sim.run_closed_loop(force_pi_controller(), _CL_F_REF[:, None], x0=cfg.default_state())
    errors = {}
    for name in ("v", "pA", "F"):
        r = closed_loop_reference[:, cfg.output_index(name)]
        errors[name] = float(np.abs(tr.si(name) - r).max() / np.ptp(r))
    print(f"error control, closed loop: max error / range vs Radau: {errors}")
    assert max(errors.values()) <= 5e-3, errors


def test_error_control_takes_the_coarse_step_only_where_the_motion_is_smooth(free_sim: Simulator) -> None:
    """The coarse step is rejected at the valve step from rest (break-away, pressure transient) and
    accepted during the steady slide that follows, where it matches the RK4 sub-steps."""
    cfg = free_sim.config
    sim = Simulator(cfg, SimulationSettings(error_control=_ERROR_CONTROL))
    X, _ = free_sim.run_arrays(_free_inputs(600, 14.0), x0=cfg.state(x=-0.10))
    p = cfg.p_nominal()
    w = np.array([14.0, 0.0])
    err = [float(sim.coarse_step(X[k], w, p)[1]) for k in range(600)]
    assert err[0] > 1.0 and max(err[:3]) > 1.0  # at the step from rest
    assert max(err[300:]) <= 1.0  # the steady slide
    fine = np.array(free_sim.step(X[400], w, p)).ravel()  # the fixed sub-steps
    coarse = np.array(sim.coarse_step(X[400], w, p)[0]).ravel()
    assert np.all(np.abs(coarse - fine) <= 1e-6 * np.array([state_scale(k) for k in cfg.state_names]))


@pytest.mark.parametrize("refine", [0, 2])
def test_error_control_that_rejects_every_step_is_the_fixed_step_bit_for_bit(free_sim: Simulator, refine: int) -> None:
    """With a tolerance nothing meets, every sample takes the fixed sub-steps (refined ``refine``
    times by 8): the same numbers as the fixed steps of ``max_step / 8**refine``."""
    cfg = free_sim.config
    strict = Simulator(cfg, SimulationSettings(error_control=ErrorControl(tolerance=1e-300, refine=refine)))
    fixed = Simulator(cfg, SimulationSettings(error_control=None, max_step=1.25e-4 / 8**refine))
    a, _ = fixed.run_arrays(_free_inputs(200, 14.0), x0=cfg.state(x=-0.10))
    b, _ = strict.run_arrays(_free_inputs(200, 14.0), x0=cfg.state(x=-0.10))
    assert np.array_equal(a, b)


def test_error_control_falls_back_to_etdrk4_at_the_stroke_end(free_sim: Simulator) -> None:
    """Into the +170 mm stop with the valve open: the coarse step is unstable there, its estimate
    rejects it, and the ETDRK4 sub-steps rest at the stop."""
    st = SimulationSettings(integrator=Integrator.ETDRK4, error_control=_ERROR_CONTROL)
    X, _ = Simulator(free_sim.config, st).run_arrays(_free_inputs(300, 30.0), x0=free_sim.config.state(x=0.16))
    _assert_resting_at_stop(X[-1], free_sim.config.params)


def test_bad_error_control_settings_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="tolerance"):
        ErrorControl(tolerance=0.0)
    with pytest.raises(ConfigurationError, match="EmbeddedPair"):
        ErrorControl(pair="dp54")  # type: ignore[arg-type]
    for bad in (True, 2.5, 2.0, -1, 5):
        with pytest.raises(ConfigurationError, match="refine must be an integer number of levels from 0 to 4"):
            ErrorControl(refine=bad)  # type: ignore[arg-type]
    assert ErrorControl(refine=np.int64(2)).refine == 2 and type(ErrorControl(refine=np.int64(2)).refine) is int
    with pytest.raises(ConfigurationError, match="max_step"):
        ErrorControl(max_step=float("nan"))
    with pytest.raises(ConfigurationError, match="ErrorControl"):
        SimulationSettings(error_control=1e-5)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="no error scale"):
        state_scale("theta")


# ------------------------------------------------------------------------------ zero-copy calls
def test_evaluate_equals_the_plain_call_bit_for_bit(free_sim: Simulator, rng: np.random.Generator) -> None:
    """``sim.evaluate`` (zero-copy buffer) returns the plain call's numbers, for a horizon and for a
    mapped horizon whose single-instance inputs it repeats as the map does; a transposed input is
    not silently reinterpreted (the plain call refuses it)."""
    cfg = free_sim.config
    n = 40
    H = free_sim.horizon(n)
    W = np.vstack([rng.uniform(-30, 30, n), rng.uniform(-500, 500, n)])
    x0, p = cfg.state(x=0.02, pA=20e5, pB=15e5), cfg.p_nominal()
    plain = [np.array(o) for o in H(x0, W, p)]
    fast = evaluate(H, x0, W, p)
    assert len(fast) == len(plain) and all(np.array_equal(a, b) for a, b in zip(plain, fast, strict=True))
    P = np.tile(p[:, None], (1, 3)) * rng.uniform(0.9, 1.1, (p.size, 3))
    M = H.map(3)
    plain = [np.array(o) for o in M(x0, W, P)]
    fast = evaluate(M, x0, W, P)
    assert all(np.array_equal(a, b) for a, b in zip(plain, fast, strict=True))
    with pytest.raises(RuntimeError):
        evaluate(H, x0, W.T, p)


def test_evaluate_reuses_its_buffer_safely(free_sim: Simulator, rng: np.random.Generator) -> None:
    """The buffer a thread keeps bound to a Function never leaks into results already returned, and
    two threads evaluating the same Function at once each get the plain call's numbers."""
    import threading

    cfg = free_sim.config
    n = 30
    H = free_sim.horizon(n)
    p = cfg.p_nominal()
    cases = [
        (cfg.state(x=rng.uniform(-0.1, 0.1), pA=20e5, pB=15e5), np.vstack([rng.uniform(-30, 30, n), np.zeros(n)]))
        for _ in range(6)
    ]
    expected = [[np.array(o) for o in H(x0, W, p)] for x0, W in cases]
    first = evaluate(H, *cases[0], p)
    evaluate(H, *cases[1], p)  # the same bound buffer, other inputs
    assert all(np.array_equal(a, b) for a, b in zip(first, expected[0], strict=True))
    failures = []

    def work(offset: int) -> None:
        for rep in range(20):
            k = (offset + rep) % len(cases)
            got = evaluate(H, *cases[k], p)
            if not all(np.array_equal(a, b) for a, b in zip(got, expected[k], strict=True)):
                failures.append(k)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []


def test_evaluate_keeps_a_bounded_amount_of_memory(free_sim: Simulator, monkeypatch) -> None:
    """A thread keeps buffers up to a byte limit (least recently used dropped first); a buffer above
    the limit serves its call only. The numbers are the plain call's either way."""
    import pgnn_casadi.sim._simulator as sm

    cfg = free_sim.config
    p = cfg.p_nominal()
    x0 = cfg.state(x=0.0, pA=20e5, pB=15e5)
    horizons = [free_sim.horizon(n) for n in (20, 40, 80)]
    sizes = [sm._Bound(H).nbytes for H in horizons]
    monkeypatch.setattr(sm, "_BOUND_BYTES_PER_THREAD", sizes[1] + sizes[0])
    monkeypatch.setattr(sm._LOCAL, "cache", sm.collections.OrderedDict(), raising=False)
    monkeypatch.setattr(sm._LOCAL, "nbytes", 0, raising=False)
    for H in (*horizons, horizons[0], horizons[1]):
        n = H.size_in(1)[1]
        W = np.vstack([np.full(n, 10.0), np.zeros(n)])
        got = evaluate(H, x0, W, p)
        assert all(np.array_equal(a, np.array(b)) for a, b in zip(got, H(x0, W, p), strict=True))
        assert sm._LOCAL.nbytes == sum(b.nbytes for b in sm._LOCAL.cache.values()) <= sm._BOUND_BYTES_PER_THREAD
    kept = [b.fn for b in sm._LOCAL.cache.values()]
    assert horizons[2] not in kept  # above the limit: never kept
    assert kept == [horizons[0], horizons[1]]


@pytest.mark.slow
def test_refined_error_control_follows_the_break_away_from_rest() -> None:
    """The rig's two cylinders from rest, cylinder 2 at 40 mm/s, cylinder 1's force PI on ramps of
    1-5 kN (the closed_loop benchmark's loop, PI alone, ideal preset, 4 ms samples), 2 s against the
    same PI around Radau (rtol 1e-9) sample by sample. The slow break-away (the Stribeck branch is
    unstable, time constant ~33 us) is under-resolved by the 0.125 ms sub-steps: the unrefined error
    control (``refine=0``, the default before 2026-12-16) is several % of v's range off; the default
    (``refine=3``) refines the steps there and stays within 0.5 % of every channel's range
    (simulation guide, "Refinement")."""
    from pgnn_casadi.closed_loop import ForceController
    from pgnn_casadi.sim import VirtualRig, random_ramps, stroke_velocity_schedule

    rig = VirtualRig.ideal(paper_parameters())
    cfg, p = rig.configuration(), rig.p()
    fs, n = 250.0, 500
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=None, gains=FORCE_PI_GAINS)
    ctrl = fc.controller(fs=fs)
    v_ref = stroke_velocity_schedule(n / fs, fs=fs, speed=0.04, x0=-0.15, x_limit=0.15)
    F_ref = random_ramps((n + 1) / fs, fs=fs, low=1000.0, high=5000.0, seed=2, start=1000.0)
    x0 = np.array(cfg.state(x=-0.15)).ravel()
    c0 = np.array(fc.initial_state(float(F_ref[0])), dtype=float)
    chans = [cfg.output_index(k) for k in ("v", "pA", "F")]
    y_idx = [cfg.output_index(k) for k in ctrl.measured]
    u_idx = [cfg.input_index(k) for k in ctrl.commands]
    atol = [1e-9 * state_scale(s) for s in cfg.state_names]
    x, c, ref = x0.copy(), c0.copy(), []
    for k in range(n):  # the same controller Function around Radau, inputs held per sample
        w = np.zeros(cfg.nw)
        w[cfg.input_index("v_ref")] = v_ref[k]
        y = np.array(cfg.output(x, w, p)).ravel()
        u, c = (np.array(o).ravel() for o in ctrl.function(y[y_idx], np.array([F_ref[k], F_ref[k + 1]]), c)[:2])
        w[u_idx] = u
        ref.append(np.array(cfg.output(x, w, p)).ravel()[chans])
        x = _radau(cfg.rhs, x, w, p, 1 / fs, [1 / fs], atol)[:, -1]
    ref = np.array(ref)
    R = np.vstack([F_ref[:n], F_ref[1 : n + 1]])
    W = np.zeros((cfg.nw, n))
    W[cfg.input_index("v_ref")] = v_ref
    errors = {}
    cases = (
        ("refine=0", ErrorControl(refine=0)),
        ("refine=2", ErrorControl(refine=2)),
        ("default", ErrorControl()),  # refine=3
    )
    for label, ec in cases:
        sim = Simulator(cfg, SimulationSettings(fs=fs, error_control=ec))
        N = np.zeros((cfg.output.size1_out(0), n))
        Y = evaluate(sim.closed_loop_horizon(ctrl, n), np.r_[x0, c0], R, W, p, N)[0]
        errors[label] = (np.abs(Y[chans].T - ref).max(axis=0) / np.ptp(ref, axis=0)).tolist()
    print(f"break-away from rest, max error / range (v, pA, F) vs Radau: {errors}")
    assert max(errors["default"]) <= 5e-3, errors
    assert errors["refine=0"][0] > 0.02, errors  # the unrefined limit, as the guide states it
