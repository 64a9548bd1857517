"""Acceptance check 2: the CasADi right-hand sides equal an independent numpy implementation.

The reference below is written from the paper's equations (Eqs. 1-9 for the cylinder, Eqs. 11-13 for
the material) and the documented sign conventions of the valve and the rig; it does not import
``pgnn_casadi.plant`` or ``pgnn_casadi.plant`` equations. States and inputs are drawn at random,
*and so are the parameters* (every entry of the symbolic parameter vector ``p`` is perturbed per
sample), so a parameter wired to the wrong slot of ``p`` fails too.

Comparison region (where the documented smoothing is inactive): ``|x| <= 150 mm`` (end stops at
170 mm), pressures 2..60 bar (cavitation fade below 0.3 bar), ``|v| >= 1 mm/s`` (Karnopp band
0.1 mm/s), ``|dp| >= 1 bar`` across every active valve edge (square-root blend band 1 bar) and
chamber volumes above the 2 cm^3 floor. Tolerance: 1e-9 relative, i.e.
``|f - f_ref| <= 1e-9 * max(|f_ref|, 1e-3 * S)`` where ``S`` is the sum of the magnitudes of the
terms of that equation: plain relative error unless the terms cancel to better than 1e-3 of their
size (then round-off of either implementation is amplified and the term scale is the honest
reference). The plain relative error is reported as well.

The documented smoothing bands themselves (stick band, cavitation fade, end stops, volume floor)
are tested at the end against their documented formulas.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
import pytest

from pgnn_casadi import plant as model
from pgnn_casadi.plant import (
    BAR,
    PARAMETER_NAMES,
    ConfigKind,
    FreeCylinder,
    ParameterSet,
    PrescribedMotion,
    Process,
    Rig,
    RigLayout,
    ValveCharacteristic,
)

N_DRAW = 6000  # drawn samples; those outside the comparison region are dropped
N_MIN = 1000  # compared samples required per configuration
RTOL = 1e-9

Arr = np.ndarray
Edge = Callable[[Arr, Arr], Arr]  # (u >= 0 in %, signed dp in Pa) -> flow (m^3/s)


# ------------------------------------------------------------------------------ reference
def orifice_law(Q_nom: float, dp_nom: float) -> Edge:
    """Eq. 15-style orifice per edge: Q = Q_nom u/100 sign(dp) sqrt(|dp|/dp_nom)."""

    def edge(u: Arr, dp: Arr) -> Arr:
        return Q_nom * u / 100.0 * np.sign(dp) * np.sqrt(np.abs(dp) / dp_nom)

    return edge


@pytest.fixture(scope="module")
def orifice_edge(orifice_valve: ValveCharacteristic) -> Edge:
    """The reference edge law with the constants of the conftest's orifice valve."""
    return orifice_law(orifice_valve.Q_nom, orifice_valve.dp_nom)


def active_drops(u: Arr, pA: Arr, pB: Arr, pS: Arr, pT: Arr) -> tuple[Arr, Arr]:
    """Pressure drops across the two metering edges that are open at opening u."""
    fwd = u >= 0
    return np.where(fwd, pS - pA, pA - pT), np.where(fwd, pB - pT, pS - pB)


def chamber_flows(edge: Edge, u: Arr, pA: Arr, pB: Arr, pS: Arr, pT: Arr) -> tuple[Arr, Arr]:
    """Q_A into chamber A and Q_B out of chamber B (Eqs. 4-5 signs).

    u >= 0: P->A and B->T; u < 0: P->B and A->T; the flow follows the pressure drop.
    """
    a = np.abs(u)
    fwd = u >= 0
    Q_A = np.where(fwd, edge(a, pS - pA), -edge(a, pA - pT))
    Q_B = np.where(fwd, edge(a, pB - pT), -edge(a, pS - pB))
    return Q_A, Q_B


def pressure_rates(
    x: Arr, v: Arr, pA: Arr, pB: Arr, Q_A: Arr, Q_B: Arr, k: dict[str, Arr]
) -> tuple[Arr, Arr, Arr, Arr]:
    """Eqs. 4-7 solved for dp/dt; also returns the term scales beta/V * sum|terms|."""
    V_A = k["V_A0"] + k["A_A"] * x  # Eq. 6
    V_B = k["V_B0"] - k["A_B"] * x  # Eq. 7
    Q_i = k["C_i"] * (pA - pB)
    dpA = k["beta"] / V_A * (Q_A - Q_i - k["A_A"] * v)  # Eq. 4
    dpB = k["beta"] / V_B * (-Q_B + Q_i - k["C_e"] * pB + k["A_B"] * v)  # Eq. 5
    sA = k["beta"] / V_A * (np.abs(Q_A) + np.abs(Q_i) + np.abs(k["A_A"] * v))
    sB = k["beta"] / V_B * (np.abs(Q_B) + np.abs(Q_i) + np.abs(k["C_e"] * pB) + np.abs(k["A_B"] * v))
    return dpA, dpB, sA, sB


def stribeck(v: Arr, k: dict[str, Arr]) -> Arr:
    """Eq. 9 with F_int0 = 0 (horizontal cylinder)."""
    return k["sigma"] * v + np.sign(v) * (k["F_c0"] + k["F_s0"] * np.exp(-np.abs(v) / k["c_s"]))


def free_reference(X: Arr, W: Arr, k: dict[str, Arr], edge: Edge) -> tuple[Arr, Arr, Arr]:
    """Free cylinder (Eqs. 1-9): returns (xdot, term scales, y)."""
    x, v, pA, pB = X
    u, F_ext = W
    Q_A, Q_B = chamber_flows(edge, u, pA, pB, k["p_S"], k["p_T"])
    Q_A, Q_B = k["valve_gain"] * Q_A, k["valve_gain"] * Q_B
    dpA, dpB, sA, sB = pressure_rates(x, v, pA, pB, Q_A, Q_B, k)
    F_act = pA * k["A_A"] - pB * k["A_B"]  # Eq. 3
    F_int = stribeck(v, k)
    dv = (F_act - F_int - F_ext) / k["m"]  # Eq. 1
    s_v = (np.abs(pA * k["A_A"]) + np.abs(pB * k["A_B"]) + np.abs(F_int) + np.abs(F_ext)) / k["m"]
    y = np.vstack([x, v, pA, pB, u, F_act, F_ext])
    return np.vstack([v, dv, dpA, dpB]), np.vstack([np.abs(v), s_v, sA, sB]), y


def process_reference(X: Arr, W: Arr, k: dict[str, Arr], edge: Edge) -> tuple[Arr, Arr, Arr]:
    """Cylinder pushing the material (Eqs. 1-13), moving forward (v > 0).

    Eq. 11 with the lag of Eq. 13 as a state ``lag`` driven by max(dF, 0): for F_p >= F_yield,
    F_ext = F_yield + lag; for F_p < F_yield (the samples drawn there have lag = 0), F_ext = F_p.
    """
    x, v, pA, pB, lag = X
    (u,) = W
    Q_A, Q_B = chamber_flows(edge, u, pA, pB, k["p_S"], k["p_T"])
    Q_A, Q_B = k["valve_gain"] * Q_A, k["valve_gain"] * Q_B
    dpA, dpB, sA, sB = pressure_rates(x, v, pA, pB, Q_A, Q_B, k)
    F_act = pA * k["A_A"] - pB * k["A_B"]
    F_int = stribeck(v, k)
    F_p = F_act - F_int
    dF = F_p - k["F_yield"]  # Eq. 12
    F_ext = np.where(F_p < k["F_yield"], F_p, k["F_yield"]) + lag  # Eq. 11
    dlag = (np.maximum(dF, 0.0) - lag) / k["tau_ext"]  # Eq. 13 as tau dF/dt + F = dF
    dv = (F_p - F_ext) / k["m"]
    s_v = (np.abs(pA * k["A_A"]) + np.abs(pB * k["A_B"]) + np.abs(F_int) + np.abs(F_ext)) / k["m"]
    s_lag = (np.abs(dF) + np.abs(lag)) / k["tau_ext"]
    y = np.vstack([x, v, pA, pB, u, F_act, F_ext, F_p])
    return (np.vstack([v, dv, dpA, dpB, dlag]), np.vstack([np.abs(v), s_v, sA, sB, s_lag]), y)


def rig_reference(
    X: Arr, W: Arr, k: dict[str, Arr], edge: Edge, loop: tuple[float, float, float]
) -> tuple[Arr, Arr, Arr]:
    """Two identical cylinders rigidly coupled face to face (opposed layout).

    Cylinder 2's position and velocity are -x, -v; its force p_A2 A_A - p_B2 A_B acts against
    cylinder 1. Moving mass 2 m, two frictions. Cylinder 2's valve: a continuous PI on
    e = v_ref - v (cylinder 1's direction), u2 = sat(-(kp e + ki I)) in its own direction, with the
    integrator held while the output saturates in the direction of the error.
    """
    kp, ki, u_max = loop
    x, v, pA, pB, pA2, pB2, I = X
    u, v_ref = W
    e = v_ref - v
    u2_lin = -(kp * e + ki * I)
    u2 = np.clip(u2_lin, -u_max, u_max)
    held = ((u2_lin >= u_max) & (-e > 0)) | ((u2_lin <= -u_max) & (-e < 0))
    dI = np.where(held, 0.0, e)
    g = k["valve_gain"]
    Q_A, Q_B = chamber_flows(edge, u, pA, pB, k["p_S"], k["p_T"])
    dpA, dpB, sA, sB = pressure_rates(x, v, pA, pB, g * Q_A, g * Q_B, k)
    Q_A2, Q_B2 = chamber_flows(edge, u2, pA2, pB2, k["p_S"], k["p_T"])
    dpA2, dpB2, sA2, sB2 = pressure_rates(-x, -v, pA2, pB2, g * Q_A2, g * Q_B2, k)
    F1 = pA * k["A_A"] - pB * k["A_B"]
    F2 = pA2 * k["A_A"] - pB2 * k["A_B"]
    F_int = 2.0 * stribeck(v, k)
    dv = (F1 - F2 - F_int) / (2.0 * k["m"])
    s_v = (
        np.abs(pA * k["A_A"]) + np.abs(pB * k["A_B"]) + np.abs(pA2 * k["A_A"]) + np.abs(pB2 * k["A_B"]) + np.abs(F_int)
    ) / (2.0 * k["m"])
    y = np.vstack([x, v, pA, pB, u, F1, pA2, pB2, u2, F2, v_ref])
    xdot = np.vstack([v, dv, dpA, dpB, dpA2, dpB2, dI])
    scale = np.vstack([np.abs(v), s_v, sA, sB, sA2, sB2, np.abs(e)])
    return xdot, scale, y


def prescribed_reference(X: Arr, W: Arr, k: dict[str, Arr], edge: Edge) -> tuple[Arr, Arr, Arr]:
    """Only Eqs. 4-7, with x and v given."""
    pA, pB = X
    u, x, v = W
    Q_A, Q_B = chamber_flows(edge, u, pA, pB, k["p_S"], k["p_T"])
    dpA, dpB, sA, sB = pressure_rates(x, v, pA, pB, k["valve_gain"] * Q_A, k["valve_gain"] * Q_B, k)
    y = np.vstack([x, v, pA, pB, u, pA * k["A_A"] - pB * k["A_B"]])
    return np.vstack([dpA, dpB]), np.vstack([sA, sB]), y


# ------------------------------------------------------------------------------ sampling
def random_parameters(ps: ParameterSet, rng: np.random.Generator, n: int) -> dict[str, Arr]:
    """Per-sample parameters: every entry of p perturbed (C_e, which is 0 in the paper, drawn)."""
    k = {name: getattr(ps, name) * rng.uniform(0.8, 1.25, n) for name in PARAMETER_NAMES}
    k["A_A"] = ps.A_A * rng.uniform(0.9, 1.1, n)
    k["A_B"] = ps.A_B * rng.uniform(0.9, 1.1, n)
    k["V_A0"] = ps.V_A0 * rng.uniform(1.0, 1.3, n)
    k["V_B0"] = ps.V_B0 * rng.uniform(1.0, 1.3, n)
    k["C_e"] = rng.uniform(0.0, 2e-12, n)
    k["p_S"] = rng.uniform(45.0, 70.0, n) * BAR
    k["p_T"] = rng.uniform(0.5, 2.0, n) * BAR
    k["valve_gain"] = rng.uniform(0.7, 1.3, n)
    return k


def p_matrix(k: dict[str, Arr]) -> Arr:
    """Model parameter vectors as columns, in the documented order MODEL_PARAMETERS."""
    return np.vstack([k[name] for name in model.MODEL_PARAMETERS])


def random_velocity(rng: np.random.Generator, n: int, *, forward_only: bool = False) -> Arr:
    mag = 10.0 ** rng.uniform(-3.0, -0.5, n)  # 1 mm/s .. 316 mm/s
    return mag if forward_only else mag * rng.choice([-1.0, 1.0], n)


def in_region(x: Arr, u: Arr, pA: Arr, pB: Arr, k: dict[str, Arr]) -> Arr:
    """Active-edge drops >= 1 bar and both chamber volumes well above the 2 cm^3 floor."""
    d1, d2 = active_drops(u, pA, pB, k["p_S"], k["p_T"])
    V_A = k["V_A0"] + k["A_A"] * x
    V_B = k["V_B0"] - k["A_B"] * x
    return (np.abs(d1) >= BAR) & (np.abs(d2) >= BAR) & (V_A > 4e-6) & (V_B > 4e-6)


def evaluate(fn: ca.Function, X: Arr, W: Arr, P: Arr) -> Arr:
    return np.array(fn.map(X.shape[1])(X, W, P))


def check_close(f: Arr, ref: Arr, scale: Arr, names: tuple[str, ...]) -> dict[str, float]:
    """Assert the documented tolerance; return the largest plain relative error per component."""
    denom = np.maximum(np.abs(ref), 1e-3 * scale)
    rel = np.abs(f - ref) / np.where(denom > 0, denom, 1.0)
    plain = np.abs(f - ref) / np.where(np.abs(ref) > 0, np.abs(ref), 1.0)
    worst = {n: float(plain[i].max()) for i, n in enumerate(names)}
    for i, n in enumerate(names):
        j = int(np.argmax(rel[i]))
        assert rel[i, j] <= RTOL, (
            f"{n}: relative error {rel[i, j]:.3g} at sample {j} (model {f[i, j]!r}, reference {ref[i, j]!r})"
        )
    return worst


# ------------------------------------------------------------------------------ tests
def test_parameter_vector_layout(paper: ParameterSet) -> None:
    assert model.MODEL_PARAMETERS == PARAMETER_NAMES + ("valve_gain",)
    assert len(model.MODEL_PARAMETERS) == 17
    p = model.parameter_vector(paper, valve_gain=1.3)
    expected = [
        paper.m,
        paper.A_A,
        paper.A_B,
        paper.beta,
        paper.p_S,
        paper.p_T,
        paper.V_A0,
        paper.V_B0,
        paper.C_i,
        paper.C_e,
        paper.sigma,
        paper.F_c0,
        paper.F_s0,
        paper.c_s,
        paper.tau_ext,
        paper.F_yield,
        1.3,
    ]
    assert p.tolist() == expected


@pytest.mark.parametrize("kind", list(ConfigKind))
def test_functions_are_named(kind: ConfigKind, orifice_params: ParameterSet) -> None:
    from pgnn_casadi.plant import make_configuration

    cfg = make_configuration(kind, orifice_params)
    for fn, out in ((cfg.rhs, "xdot"), (cfg.output, "y")):
        assert fn.name() in ("rhs", "output")
        assert fn.name_in() == ["x", "w", "p"]
        assert fn.name_out() == [out]
    assert cfg.rhs.size1_in(0) == len(cfg.state_names) == cfg.nx
    assert cfg.rhs.size1_in(1) == len(cfg.input_names)
    assert cfg.rhs.size1_in(2) == len(model.MODEL_PARAMETERS)
    assert cfg.output.size1_out(0) == len(cfg.output_names)


def test_free_cylinder_matches_numpy_reference(
    free_orifice: FreeCylinder, orifice_params: ParameterSet, rng: np.random.Generator, orifice_edge: Edge
) -> None:
    n = N_DRAW
    k = random_parameters(orifice_params, rng, n)
    x = rng.uniform(-0.15, 0.15, n)
    v = random_velocity(rng, n)
    pA, pB = rng.uniform(2.0, 60.0, (2, n)) * BAR
    u = rng.uniform(-100.0, 100.0, n)
    F_ext = rng.uniform(-8000.0, 8000.0, n)
    keep = in_region(x, u, pA, pB, k)
    assert keep.sum() >= N_MIN
    X = np.vstack([x, v, pA, pB])[:, keep]
    W = np.vstack([u, F_ext])[:, keep]
    kk = {name: a[keep] for name, a in k.items()}
    ref, scale, y_ref = free_reference(X, W, kk, orifice_edge)
    P = p_matrix(kk)
    worst = check_close(evaluate(free_orifice.rhs, X, W, P), ref, scale, free_orifice.state_names)
    np.testing.assert_allclose(evaluate(free_orifice.output, X, W, P), y_ref, rtol=1e-12, atol=1e-9)
    print(f"free cylinder, {keep.sum()} samples, max plain relative error: {worst}")


def test_free_cylinder_with_shipped_table(
    free_paper: FreeCylinder, paper: ParameterSet, rng: np.random.Generator
) -> None:
    """Valve from the package's edge-flow function (the table spline); everything else numpy.

    No |dp| band is excluded here: the edge function (with its blend) is part of the reference, so
    this checks the composition of the four edges into Q_A and Q_B everywhere.
    """
    edge_fn = paper.valve.edge_flow_function()

    def table_edge(u: Arr, dp: Arr) -> Arr:
        return np.array(edge_fn.map(u.size)(u[None, :], dp[None, :])).ravel()

    n = 3000
    k = random_parameters(paper, rng, n)
    x = rng.uniform(-0.15, 0.15, n)
    v = random_velocity(rng, n)
    pA, pB = rng.uniform(2.0, 60.0, (2, n)) * BAR
    # include exactly closed, small and full openings
    u = np.concatenate([rng.uniform(-100.0, 100.0, n - 30), np.zeros(10), [100.0] * 10, [-100.0] * 10])
    F_ext = rng.uniform(-8000.0, 8000.0, n)
    V_ok = (k["V_A0"] + k["A_A"] * x > 4e-6) & (k["V_B0"] - k["A_B"] * x > 4e-6)
    assert V_ok.sum() >= N_MIN
    X = np.vstack([x, v, pA, pB])[:, V_ok]
    W = np.vstack([u, F_ext])[:, V_ok]
    kk = {name: a[V_ok] for name, a in k.items()}
    ref, scale, _ = free_reference(X, W, kk, table_edge)
    worst = check_close(evaluate(free_paper.rhs, X, W, p_matrix(kk)), ref, scale, free_paper.state_names)
    print(f"free cylinder with the shipped table, {V_ok.sum()} samples: {worst}")


def test_process_matches_numpy_reference(
    process_orifice: Process, orifice_params: ParameterSet, rng: np.random.Generator, orifice_edge: Edge
) -> None:
    n = N_DRAW
    k = random_parameters(orifice_params, rng, n)
    k["F_yield"] = rng.uniform(1500.0, 5000.0, n)
    x = rng.uniform(-0.15, 0.15, n)
    v = random_velocity(rng, n, forward_only=True)
    pA, pB = rng.uniform(2.0, 60.0, (2, n)) * BAR
    u = rng.uniform(-100.0, 100.0, n)
    lag = np.where(rng.uniform(size=n) < 0.5, 0.0, rng.uniform(0.0, 3000.0, n))
    F_p = pA * k["A_A"] - pB * k["A_B"] - stribeck(v, k)
    keep = in_region(x, u, pA, pB, k) & ((F_p >= k["F_yield"]) | (lag == 0.0))
    assert keep.sum() >= N_MIN
    assert (F_p[keep] >= k["F_yield"][keep]).sum() > 200  # both branches of Eq. 11 are covered
    assert (F_p[keep] < k["F_yield"][keep]).sum() > 200
    X = np.vstack([x, v, pA, pB, lag])[:, keep]
    W = u[None, keep]
    kk = {name: a[keep] for name, a in k.items()}
    ref, scale, y_ref = process_reference(X, W, kk, orifice_edge)
    P = p_matrix(kk)
    worst = check_close(evaluate(process_orifice.rhs, X, W, P), ref, scale, process_orifice.state_names)
    np.testing.assert_allclose(evaluate(process_orifice.output, X, W, P), y_ref, rtol=1e-9, atol=1e-6)
    print(f"process, {keep.sum()} samples: {worst}")


def test_process_lag_below_yield_is_the_documented_continuation(process_orifice: Process) -> None:
    """Below yield with lag > 0 (after a push): F_ext = F_p + lag and the lag decays with tau_ext."""
    p = process_orifice.p_nominal()
    X = np.array([0.0, 0.01, 30e5, 10e5, 500.0])
    y = np.array(process_orifice.output(X, [0.0], p)).ravel()
    xdot = np.array(process_orifice.rhs(X, [0.0], p)).ravel()
    F_p = y[process_orifice.output_names.index("F_p")]
    assert F_p < process_orifice.params.F_yield
    assert y[process_orifice.output_names.index("F_ext")] == pytest.approx(F_p + 500.0, rel=1e-12)
    assert xdot[4] == pytest.approx(-500.0 / process_orifice.params.tau_ext, rel=1e-12)
    assert xdot[1] == pytest.approx(-500.0 / process_orifice.params.m, rel=1e-9)


def test_rig_matches_numpy_reference(
    rig_orifice: Rig, orifice_params: ParameterSet, rng: np.random.Generator, orifice_edge: Edge
) -> None:
    assert rig_orifice.layout is RigLayout.OPPOSED
    loop = rig_orifice.velocity_loop
    n = N_DRAW
    k = random_parameters(orifice_params, rng, n)
    x = rng.uniform(-0.15, 0.15, n)
    v = random_velocity(rng, n)
    pA, pB, pA2, pB2 = rng.uniform(2.0, 60.0, (4, n)) * BAR
    I = rng.uniform(-0.03, 0.03, n)  # spans the PI output well beyond +-100 % (saturation)
    u = rng.uniform(-100.0, 100.0, n)
    v_ref = rng.uniform(-0.2, 0.2, n)
    u2 = np.clip(-(loop.kp * (v_ref - v) + loop.ki * I), -loop.u_max, loop.u_max)
    keep = in_region(x, u, pA, pB, k) & in_region(-x, u2, pA2, pB2, k)
    assert keep.sum() >= N_MIN
    assert (np.abs(u2[keep]) == loop.u_max).sum() > 100  # saturated samples are covered
    X = np.vstack([x, v, pA, pB, pA2, pB2, I])[:, keep]
    W = np.vstack([u, v_ref])[:, keep]
    kk = {name: a[keep] for name, a in k.items()}
    ref, scale, y_ref = rig_reference(X, W, kk, orifice_edge, (loop.kp, loop.ki, loop.u_max))
    P = p_matrix(kk)
    worst = check_close(evaluate(rig_orifice.rhs, X, W, P), ref, scale, rig_orifice.state_names)
    np.testing.assert_allclose(evaluate(rig_orifice.output, X, W, P), y_ref, rtol=1e-12, atol=1e-9)
    print(f"rig, {keep.sum()} samples: {worst}")


def test_prescribed_motion_matches_numpy_reference(
    prescribed_orifice: PrescribedMotion, orifice_params: ParameterSet, rng: np.random.Generator, orifice_edge: Edge
) -> None:
    n = N_DRAW
    k = random_parameters(orifice_params, rng, n)
    x = rng.uniform(-0.15, 0.15, n)
    v = rng.uniform(-0.3, 0.3, n)  # no friction here: any velocity, including 0
    v[:20] = 0.0  # blocked piston
    pA, pB = rng.uniform(2.0, 60.0, (2, n)) * BAR
    u = rng.uniform(-100.0, 100.0, n)
    keep = in_region(x, u, pA, pB, k)
    assert keep.sum() >= N_MIN
    X = np.vstack([pA, pB])[:, keep]
    W = np.vstack([u, x, v])[:, keep]
    kk = {name: a[keep] for name, a in k.items()}
    ref, scale, y_ref = prescribed_reference(X, W, kk, orifice_edge)
    P = p_matrix(kk)
    worst = check_close(evaluate(prescribed_orifice.rhs, X, W, P), ref, scale, prescribed_orifice.state_names)
    np.testing.assert_allclose(evaluate(prescribed_orifice.output, X, W, P), y_ref, rtol=1e-12, atol=1e-9)
    print(f"prescribed motion, {keep.sum()} samples: {worst}")


def test_parameter_sensitivities_from_ad(free_orifice: FreeCylinder, orifice_edge: Edge) -> None:
    """Exact derivatives w.r.t. p (CasADi AD) against the analytic partials of Eqs. 1-9."""
    x = ca.SX.sym("x", 4)
    w = ca.SX.sym("w", 2)
    p = ca.SX.sym("p", len(model.MODEL_PARAMETERS))
    J = ca.Function("J", [x, w, p], [ca.jacobian(free_orifice.rhs(x, w, p), p)])
    pn = free_orifice.p_nominal()
    X = np.array([0.02, 0.05, 30e5, 12e5])
    W = np.array([20.0, 100.0])
    Jn = np.array(J(X, W, pn))
    ix = {name: i for i, name in enumerate(model.MODEL_PARAMETERS)}
    ps = free_orifice.params
    V_A = ps.V_A0 + ps.A_A * X[0]
    Q_A, _ = chamber_flows(orifice_edge, W[:1], X[2:3], X[3:4], np.array([ps.p_S]), np.array([ps.p_T]))
    v = X[1]
    assert Jn[1, ix["sigma"]] == pytest.approx(-v / ps.m, rel=1e-12)
    assert Jn[1, ix["F_c0"]] == pytest.approx(-1.0 / ps.m, rel=1e-12)
    assert Jn[1, ix["F_s0"]] == pytest.approx(-np.exp(-v / ps.c_s) / ps.m, rel=1e-12)
    assert Jn[2, ix["C_i"]] == pytest.approx(-ps.beta / V_A * (X[2] - X[3]), rel=1e-12)
    assert Jn[2, ix["valve_gain"]] == pytest.approx(ps.beta / V_A * Q_A[0], rel=1e-12)
    assert Jn[3, ix["C_e"]] == pytest.approx(-ps.beta / (ps.V_B0 - ps.A_B * X[0]) * X[3], rel=1e-12)
    assert Jn[0].tolist() == [0.0] * len(model.MODEL_PARAMETERS)  # dx/dt = v only


# ------------------------------------------------------------------------------ smoothing bands
def _rhs(cfg: FreeCylinder, X: list[float], W: list[float]) -> np.ndarray:
    return np.array(cfg.rhs(X, W, cfg.p_nominal())).ravel()


def test_stick_band_holds_and_breaks_away(free_orifice: FreeCylinder) -> None:
    ps = free_orifice.params
    opts = free_orifice.options
    F_break = ps.sigma * opts.v_stick + ps.F_c0 + ps.F_s0 * np.exp(-opts.v_stick / ps.c_s)
    # at rest with equal 5 bar: 5e5 (A_A - A_B) = 320.5 N < F_break: the piston stays stuck
    assert _rhs(free_orifice, [0.0, 0.0, 5e5, 5e5], [0.0, 0.0])[1] == 0.0
    # above break-away it accelerates with the excess
    F_act = 40e5 * ps.A_A - 5e5 * ps.A_B
    assert _rhs(free_orifice, [0.0, 0.0, 40e5, 5e5], [0.0, 0.0])[1] == pytest.approx(
        (F_act - F_break) / ps.m, rel=1e-12
    )
    # inside the band, below break-away, the creep decays with tau_stick
    v = 0.5 * opts.v_stick
    assert _rhs(free_orifice, [0.0, v, 5e5, 5e5], [0.0, 0.0])[1] == pytest.approx(-v / opts.tau_stick, rel=1e-9)
    # just outside the band Eq. 9 holds exactly
    v = 1.001 * opts.v_stick
    F_int = ps.sigma * v + ps.F_c0 + ps.F_s0 * np.exp(-v / ps.c_s)
    assert _rhs(free_orifice, [0.0, v, 5e5, 5e5], [0.0, 0.0])[1] == pytest.approx(
        (5e5 * (ps.A_A - ps.A_B) - F_int) / ps.m, rel=1e-12
    )


def test_cavitation_fade_keeps_pressure_non_negative(prescribed_orifice: PrescribedMotion) -> None:
    """Extending with the valve closed empties chamber A: its outflow fades out below 0.3 bar."""
    ps = prescribed_orifice.params
    p_cav = prescribed_orifice.options.p_cavitation
    p = prescribed_orifice.p_nominal()

    def dpA(pA: float) -> float:
        return float(prescribed_orifice.rhs([pA, 10e5], [0.0, 0.0, 0.05], p)[0])

    V_A = ps.V_A0
    exact = lambda pA: ps.beta / V_A * (-ps.C_i * (pA - 10e5) - ps.A_A * 0.05)  # noqa: E731
    assert dpA(0.0) == 0.0
    s = 0.5
    assert dpA(s * p_cav) == pytest.approx(s * s * (3 - 2 * s) * exact(s * p_cav), rel=1e-12)
    assert dpA(p_cav) == pytest.approx(exact(p_cav), rel=1e-12)
    assert dpA(2 * p_cav) == pytest.approx(exact(2 * p_cav), rel=1e-12)
    # inflow is never faded (a chamber at 0 Pa refills)
    assert float(prescribed_orifice.rhs([0.0, 10e5], [0.0, 0.0, -0.05], p)[0]) > 0


def test_end_stops_and_volume_floor(free_orifice: FreeCylinder) -> None:
    opts = free_orifice.options
    half = free_orifice.half_stroke
    assert half == pytest.approx(0.17)
    f = model.end_stop_force
    assert float(f(ca.DM(half), 0.3, half, opts)) == 0.0
    assert float(f(ca.DM(-half), -0.3, half, opts)) == 0.0
    assert float(f(ca.DM(half + 0.005), 0.01, half, opts)) == pytest.approx(-(opts.k_stop * 0.005 + opts.c_stop * 0.01))
    assert float(f(ca.DM(-half - 0.005), -0.01, half, opts)) == pytest.approx(opts.k_stop * 0.005 + opts.c_stop * 0.01)
    # a stop only pushes, never pulls (bouncing off with large velocity)
    assert float(f(ca.DM(half + 0.001), -10.0, half, opts)) == 0.0
    ps = free_orifice.params
    V_A, V_B = model.chamber_volumes(ca.DM(0.2), model.unpack(ca.DM(free_orifice.p_nominal())), opts)
    assert float(V_B) == opts.V_min
    assert float(V_A) == pytest.approx(ps.V_A0 + ps.A_A * 0.2)
    # past the end stop the stop force drives the piston back
    xdot = _rhs(free_orifice, [half + 0.002, 0.0, 20e5, 5e5], [0.0, 0.0])
    assert xdot[1] < -1e3
