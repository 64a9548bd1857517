"""The simulator: agreement with scipy (check 5), physical sanity (check 3), RK4/mapaccum plumbing.

* Check 5: a 2 s free-cylinder step (14 % from rest at x = -100 mm) with the DEFAULT
  SimulationSettings agrees with scipy ``solve_ivp`` (Radau, rtol 1e-9, exact Jacobian from CasADi)
  on the same right-hand side to 0.5 % of each channel's range at every log sample.
* Check 3: steady free velocity = edge flow / area; compressibility under prescribed motion with a
  closed valve and no leakage, p - p0 = beta ln(V0/V); internal leakage of a blocked piston
  equalises the pressures exponentially, conserving V_A p_A + V_B p_B; monotone step responses.
* Plumbing: the sample step is ``substeps`` classical RK4 steps (checked against an RK4 written
  here), the horizon composes them, the closed loop equals a Python loop with an independent PI.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pgnn_casadi.errors import ConfigurationError
from pgnn_casadi.plant import BAR, FreeCylinder, ParameterSet, PrescribedMotion, Process
from pgnn_casadi.sim import FORCE_PI_GAINS, SimulationSettings, Simulator, force_pi_controller

FS = 1000.0


def _no_leakage(cfg: FreeCylinder | PrescribedMotion) -> np.ndarray:
    p = cfg.p_nominal()
    p[[8, 9]] = 0.0  # C_i, C_e (order of MODEL_PARAMETERS)
    return p


def _free_inputs(n: int, u: float) -> np.ndarray:
    return np.column_stack([np.full(n, float(u)), np.zeros(n)])


# ------------------------------------------------------------------------------ check 5
def test_agrees_with_scipy_radau(free_sim: Simulator) -> None:
    """2 s step to 14 % from rest at x = -100 mm, default settings vs Radau (rtol 1e-9)."""
    cfg = free_sim.config
    assert free_sim.settings == SimulationSettings()  # the defaults, as the check demands
    n = 2000
    x0 = cfg.state(x=-0.10)
    W = _free_inputs(n, 14.0)
    tr = free_sim.run(W, x0=x0)

    p = cfg.p_nominal()
    x = ca.SX.sym("x", cfg.nx)
    f = cfg.rhs(x, ca.DM([14.0, 0.0]), p)
    F = ca.Function("rhs_and_jac", [x], [f, ca.jacobian(f, x)], ["x"], ["xdot", "J"])
    t_eval = np.arange(n) / FS
    sol = solve_ivp(
        lambda _t, y: np.array(F(y)[0]).ravel(),
        (0.0, t_eval[-1]),
        x0,
        method="Radau",
        rtol=1e-9,
        atol=[1e-10, 1e-10, 1e-3, 1e-3],
        jac=lambda _t, y: np.array(F(y)[1]),
        t_eval=t_eval,
    )
    assert sol.status == 0, sol.message
    ref = {"x": sol.y[0], "v": sol.y[1], "pA": sol.y[2], "pB": sol.y[3]}
    ref["F"] = ref["pA"] * cfg.params.A_A - ref["pB"] * cfg.params.A_B
    errors = {}
    for name, r in ref.items():
        err = np.abs(tr.si(name) - r).max() / np.ptp(r)
        errors[name] = float(err)
        assert err <= 5e-3, f"{name}: max error {err:.3%} of its range"
    assert ref["x"][-1] - ref["x"][0] > 0.1  # the piston really travelled (>100 mm)
    print(f"max error / range vs Radau: {errors}")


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
    X, _ = prescribed_orifice_sim.run_arrays(np.zeros((n, 3)), x0=[40e5, 10e5])
    t = np.arange(n) / FS
    rate = ps.C_i * ps.beta * (1 / ps.V_A0 + 1 / ps.V_B0)
    dp = X[:, 0] - X[:, 1]
    np.testing.assert_allclose(dp, 30e5 * np.exp(-rate * t), rtol=1e-9)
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


@pytest.mark.xfail(
    strict=True,
    reason=(
        "known bug: with the default 0.125 ms RK4 step the rod chamber's pressure mode at the stroke "
        "end (V_B ~ 4 cm^3, open B->T edge: time constant ~7 us) is unstable; the simulation settles "
        "into a limit cycle (v sampled at 6-8 mm/s, p_B ~ 17.6 bar) instead of rest at p_T"
    ),
)
def test_end_stop_holds_the_piston_default_step(free_sim: Simulator) -> None:
    X, _ = free_sim.run_arrays(_free_inputs(300, 30.0), x0=free_sim.config.state(x=0.16))
    _assert_resting_at_stop(X[-1], free_sim.config.params)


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


def test_horizon_composes_sample_steps(free_sim: Simulator, rng: np.random.Generator) -> None:
    cfg = free_sim.config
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
        xk = np.array(free_sim.step(xk, W[k], p)).ravel()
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
            x = np.array(sim.step(x, [u], p)).ravel()
    np.testing.assert_allclose(tr["F_N"], F_log, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(tr["u_pct"], u_log, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr["u_fb_pct"], ufb_log, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr["F_ref_N"], np.repeat(F_ref, 4))
    assert max(u_log) == g.u_max and min(u_log) < 0  # saturation and anti-windup exercised
