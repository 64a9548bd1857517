"""Tests of the operating point, the reduced model (Eqs. 14-35), the Fig. 5 analogue and the CLI.

References are independent: the paper's numbers typed from Tables 1-3, Eqs. 27-28 written out
here and linearised by python-control (finite differences) and CasADi (AD), the orifice law's
Eqs. 18-19 by hand, scipy/python-control simulations.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import control
import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.errors import OperatingPointError
from pgnn_casadi.plant import OperatingPointSpec, ValveCharacteristic, paper_parameters
from pgnn_casadi.reduce import (
    OperatingPoint,
    OperatingPointSource,
    ReducedModel,
    VelocityRelation,
    compare_step_responses,
)

LPM = 1.0 / 60000.0
BAR = 1e5

# ---- the paper's numbers, typed from Tables 1-3 and Fig. 4 (SI) ----------------------------------
M, AA, AB, BETA, PS = 10.0, 1257e-6, 616e-6, 1.5e9, 55e5
VA0, VB0 = 2.136283e-4, 1.089504e-4
SIGMA, FC0, TAU = 2000.0, 400.0, 0.002
U_HAT, PL_HAT = 14.0, 20e5
QL_HAT, CQ, CQP = 3.37 * LPM, 0.286634 * LPM, 0.019195 * LPM / BAR


def hand_coefficients(*, QL=QL_HAT, Cq=CQ, Cqp=CQP, u_hat=U_HAT, pL_hat=PL_HAT) -> dict[str, float]:
    """Eqs. 31 and 34 evaluated by hand from the paper's tables."""
    Abar = 0.5 * (AA + AB)
    Vt = VA0 + VB0
    k = 4 * BETA / Vt
    c = {
        "C1": k * Cqp,
        "C2": k * Cq,
        "C3": k * Abar * TAU / M,
        "C4": 1 / TAU + SIGMA / M,
        "C5": Abar / TAU,
        "C6": FC0 / TAU,
        "C7": k * (QL - Cq * u_hat + Cqp * pL_hat),
    }
    c["A1"] = c["C1"] + c["C4"]
    c["A0"] = c["C5"] * c["C3"] + c["C4"] * c["C1"]
    c["B1"] = c["C2"]
    c["B0"] = c["C4"] * c["C2"]
    c["C"] = c["C6"] * c["C3"] + c["C4"] * c["C7"]
    return c


def eqs_27_28(x: np.ndarray | ca.SX, u: float | ca.SX):
    """Eqs. 27-28 written out from the physical values (Q-dot read as Q-hat)."""
    Abar = 0.5 * (AA + AB)
    Vt = VA0 + VB0
    pL, F = x[0], x[1]
    dpL = 4 * BETA / Vt * (QL_HAT + CQ * (u - U_HAT) - CQP * (pL - PL_HAT) - Abar * TAU / M * F)
    dF = 1 / TAU * (pL * Abar - (1 + SIGMA * TAU / M) * F - FC0)
    return dpL, dF


def tf_coefficients(A: np.ndarray, B: np.ndarray) -> tuple[float, float, float, float]:
    """(A1, A0, B1, B0) of C (sI - A)^-1 B with C = [1, 0], for a 2-state system."""
    A1 = -np.trace(A)
    A0 = np.linalg.det(A)
    B1 = B[0, 0]
    B0 = A[0, 1] * B[1, 0] - A[1, 1] * B[0, 0]
    return A1, A0, B1, B0


@pytest.fixture(scope="module")
def paper():
    return paper_parameters()


@pytest.fixture(scope="module")
def model(paper):
    return ReducedModel.from_parameters(paper)


# ---- acceptance 1 ---------------------------------------------------------------------------------
def test_coefficients_match_hand_computation(model):
    hand = hand_coefficients()
    got = model.coefficients()
    assert list(got) == list(hand)
    for n, v in hand.items():
        assert got[n] == pytest.approx(v, rel=1e-9), n
    assert model.operating_point.source is OperatingPointSource.GIVEN
    assert model.operating_point.computed == ()


def test_operating_point_is_not_an_equilibrium_of_eq35(model):
    pL_ss, _ = model.steady_state(U_HAT)
    assert pL_ss / BAR == pytest.approx(9.03, abs=0.01)  # not pL_hat = 20 bar


def test_eq34_constant_is_the_elimination_of_eqs_29_30(model):
    # eliminate F_ext from Eqs. 29-30 at steady state by hand: pL = (B0 u + C) / A0
    for u in (5.0, 14.0, 30.0):
        A = np.array([[-model.C1, -model.C3], [model.C5, -model.C4]])
        b = np.array([model.C2 * u + model.C7, -model.C6])
        pL_ss = -np.linalg.solve(A, b)[0]
        assert pL_ss == pytest.approx((model.B0 * u + model.C) / model.A0, rel=1e-12)
        assert model.steady_state(u)[0] == pytest.approx(pL_ss, rel=1e-12)


# ---- acceptance 2 ---------------------------------------------------------------------------------
def test_coefficients_equal_python_control_linearize(model):
    def upd(t, x, u, params):
        return np.array(eqs_27_28(x, u[0]))

    sys = control.nlsys(upd, lambda t, x, u, params: x[:1], states=2, inputs=1, outputs=1, name="eqs_27_28")
    x_eq = np.array([PL_HAT, 1000.0])
    # eps = 1 (Pa, N, %): the default 1e-6 is below the rounding level of states of order 1e6 Pa
    lin = control.linearize(sys, x_eq, [U_HAT], eps=1.0)
    A1, A0, B1, B0 = tf_coefficients(np.asarray(lin.A), np.asarray(lin.B))
    for n, v in {"A1": A1, "A0": A0, "B1": B1, "B0": B0}.items():
        assert v == pytest.approx(getattr(model, n), rel=1e-4), n
    # and the transfer function of the linearisation equals Eq. 35's
    G = control.ss2tf(lin)
    num = np.ravel(G.num[0][0])
    den = np.ravel(G.den[0][0])
    np.testing.assert_allclose(num / den[0], [model.B1, model.B0], rtol=1e-4)
    np.testing.assert_allclose(den / den[0], [1.0, model.A1, model.A0], rtol=1e-4)


def test_coefficients_equal_ad_jacobians(model):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    f = ca.vertcat(*eqs_27_28(x, u))
    jac = ca.Function("eqs_27_28_jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)], ["x", "u"], ["A", "B"])
    A, B = (np.array(m) for m in jac([PL_HAT, 500.0], U_HAT))
    for name, (Aj, Bj) in {"test": (A, B), "module": model.ad_jacobians()}.items():
        A1, A0, B1, B0 = tf_coefficients(Aj, Bj)
        for n, v in {"A1": A1, "A0": A0, "B1": B1, "B0": B0}.items():
            assert v == pytest.approx(getattr(model, n), rel=1e-10), (name, n)


def test_to_control_objects(model):
    cm = model.to_control()
    np.testing.assert_allclose(np.ravel(cm.tf.num[0][0]), [model.B1, model.B0], rtol=1e-12)
    np.testing.assert_allclose(np.ravel(cm.tf.den[0][0]), [1.0, model.A1, model.A0], rtol=1e-12)
    G = control.ss2tf(cm.ss)
    den = np.ravel(G.den[0][0])
    np.testing.assert_allclose(np.ravel(G.num[0][0]) / den[0], [model.B1, model.B0], rtol=1e-9)
    assert cm.pL_offset == pytest.approx(model.C / model.A0, rel=1e-12)
    assert float(control.dcgain(cm.tf)) == pytest.approx(model.B0 / model.A0, rel=1e-12)
    # affine form with the constant input: from x_offset at u = 0 it stays there; with a step the
    # deviation is G's step response (exact superposition)
    t = np.linspace(0.0, 0.02, 201)
    U = np.vstack([np.full_like(t, 14.0), np.ones_like(t)])
    r_aff = control.forced_response(cm.ss_affine, t, U, X0=cm.x_offset)
    r_dev = control.forced_response(cm.ss, t, U[0], X0=[0.0, 0.0])
    np.testing.assert_allclose(np.ravel(r_aff.outputs), cm.pL_offset + np.ravel(r_dev.outputs), rtol=1e-8)
    # and the module's exact step response agrees with python-control's
    pL, _ = model.step_response(14.0, t, x0=cm.x_offset)
    np.testing.assert_allclose(pL, np.ravel(r_aff.outputs), rtol=1e-6)
    r0 = control.forced_response(cm.ss_affine, t, np.vstack([0 * t, 1 + 0 * t]), X0=cm.x_offset)
    np.testing.assert_allclose(np.ravel(r0.outputs), cm.pL_offset, rtol=1e-9)


def test_yield_offset_changes_only_the_constant(paper):
    a = ReducedModel.from_parameters(paper)
    b = ReducedModel.from_parameters(paper, velocity_relation=VelocityRelation.YIELD_OFFSET)
    for n in ("A1", "A0", "B1", "B0", "C1", "C2", "C3", "C4", "C5"):
        assert getattr(a, n) == getattr(b, n)
    # v = tau/m (F_ext - F_yield): by hand, C7 += C3 F_yield, C6 -= sigma F_yield / m
    Fy = 4000.0
    assert b.C7 == pytest.approx(a.C7 + a.C3 * Fy, rel=1e-12)
    assert b.C6 == pytest.approx(a.C6 - SIGMA * Fy / M, rel=1e-12)
    assert b.C == pytest.approx(b.C6 * b.C3 + b.C4 * b.C7, rel=1e-12)


# ---- acceptance 6: operating point from the valve, bad points ------------------------------------
def test_from_valve_reproduces_table3(paper):
    op = OperatingPoint.from_params(paper, from_valve=True)
    assert op.source is OperatingPointSource.VALVE
    assert set(op.computed) == {"QL_hat", "C_q", "C_qp"}
    assert op.QL_hat == pytest.approx(QL_HAT, rel=0.02)
    assert op.C_q == pytest.approx(CQ, rel=0.02)
    # the shipped table is a square-root orifice: its C_qp is ~0.0496 L/min/bar, not Table 3's 0.0192
    assert op.C_qp / LPM * BAR == pytest.approx(0.0496, abs=5e-4)
    # AD slopes agree with central differences of the same load-flow Function
    u, pL = ca.SX.sym("u"), ca.SX.sym("pL")
    f = ca.Function("q", [u, pL], [paper.valve.load_flow(u, pL, paper.p_S, paper.p_T)])
    du, dp = 1e-3, 10.0
    fd_q = (float(f(U_HAT + du, PL_HAT)) - float(f(U_HAT - du, PL_HAT))) / (2 * du)
    fd_p = -(float(f(U_HAT, PL_HAT + dp)) - float(f(U_HAT, PL_HAT - dp))) / (2 * dp)
    assert op.C_q == pytest.approx(fd_q, rel=1e-6)
    assert op.C_qp == pytest.approx(fd_p, rel=1e-5)


def test_orifice_law_gives_eqs_18_19(paper):
    # per-edge orifice Q = k u sqrt(dp); with p_T = 0 and Eq. 16 this is Eq. 15 with K = k
    k = 40 * LPM / 100 / math.sqrt(35e5)
    valve = ValveCharacteristic.orifice(Q_nom=40 * LPM, dp_nom=35e5)
    ps = paper.replace(valve=valve, p_T=0.0, operating_point=OperatingPointSpec(14.0, 20e5))
    op = OperatingPoint.from_params(ps)
    assert op.source is OperatingPointSource.VALVE
    assert op.QL_hat == pytest.approx(k * 14 * math.sqrt(0.5 * (PS - 20e5)), rel=1e-12)
    assert op.C_q == pytest.approx(k * math.sqrt(0.5 * (PS - 20e5)), rel=1e-12)  # Eq. 18
    assert op.C_qp == pytest.approx(k * 14 / (2 * math.sqrt(2 * (PS - 20e5))), rel=1e-12)  # Eq. 19


def test_table3_cqp_corresponds_to_a_dp_power_of_0_2(paper):
    # documented claim: Q_L ~ u dp^n at Eq. 16 pressures (p_T = 0) gives C_qp = n Q_L / (2 dp_edge);
    # Table 3's C_qp needs n ~ 0.2, a square root (n = 0.5) gives ~0.048 L/min/bar
    dp_edge = 0.5 * (PS - PL_HAT) / BAR
    assert CQP / LPM * BAR * 2 * dp_edge / 3.37 == pytest.approx(0.2, abs=0.001)
    assert 0.5 * 3.37 / (2 * dp_edge) == pytest.approx(0.048, abs=0.0005)
    us = [0, 5, 10, 14, 20, 30, 50, 100]
    dps = [0, 0.5, 1, 2, 4, 6, 8, 10, 12, 14, 16, 17, 18, 19, 20, 22, 25, 30, 40, 60]
    K = 3.37 / (14 * 17.5**0.2)
    valve = ValveCharacteristic.from_table(us, dps, [[K * u * d**0.2 for d in dps] for u in us], source="dp^0.2")
    ps = paper.replace(valve=valve, p_T=0.0, operating_point=OperatingPointSpec(14.0, 20e5))
    op = OperatingPoint.from_params(ps)
    assert op.QL_hat == pytest.approx(QL_HAT, rel=1e-6)
    assert op.C_qp == pytest.approx(CQP, rel=0.01)


def test_partial_spec_computes_only_the_missing(paper):
    ps = paper.replace(operating_point=OperatingPointSpec(14.0, 20e5, QL_hat=QL_HAT, C_q=CQ))
    op = OperatingPoint.from_params(ps)
    assert op.source is OperatingPointSource.VALVE and op.computed == ("C_qp",)
    assert op.C_q == CQ


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"u_hat": 0.0, "from_valve": True}, "u_hat > 0"),
        ({"u_hat": -3.0, "from_valve": True}, "u_hat > 0"),
        ({"pL_hat": 55e5, "from_valve": True}, "< p_S"),
        ({"pL_hat": 70e5, "from_valve": True}, "< p_S"),
        ({"u_hat": 150.0, "from_valve": True}, "C_q = dQ_L/du"),
        ({"u_hat": 20.0}, "--from-valve"),
    ],
)
def test_bad_operating_points(paper, kwargs, message):
    with pytest.raises(OperatingPointError, match=message.replace("(", r"\(").replace("+", r"\+")):
        OperatingPoint.from_params(paper, **kwargs)


def test_negative_cqp_is_refused():
    with pytest.raises(OperatingPointError, match="-dQ_L/dp_L"):
        OperatingPoint(u_hat=14.0, pL_hat=20e5, QL_hat=QL_HAT, C_q=CQ, C_qp=-CQP, source=OperatingPointSource.GIVEN)


# ---- CLI ------------------------------------------------------------------------------------------
def test_cli_json(capsys):
    assert main(["linearize", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["operating_point"]) == {"u_hat", "pL_hat", "QL_hat", "C_q", "C_qp", "source"}
    assert out["operating_point"]["source"] == "given"
    assert out["operating_point"]["pL_hat"] == 2e6  # SI: Pa
    assert list(out["coefficients"]) == ["C1", "C2", "C3", "C4", "C5", "C6", "C7", "A1", "A0", "B1", "B0", "C"]
    hand = hand_coefficients()
    for n, v in out["coefficients"].items():
        assert v == pytest.approx(hand[n], rel=1e-9)
    d = out["discrete"]
    assert d["Ts"] == 0.004 and d["scheme"] == "consistent"
    assert len(d["A_prime"]) == 4 and len(d["B_prime"]) == 2 and len(d["theta_phy"]) == 6
    assert d["regressor"] == ["pL[k+1]", "pL[k]", "pL[k-1]", "pL[k-2]", "u[k-1]", "1"]
    assert 0 < d["u_pole"] < 1
    assert {"D_prime", "u_pole"} <= set(d)
    u = out["units"]
    assert u["pL_hat"] == "Pa" and u["u_hat"] == "%" and u["C_qp"] == "m^3/(s*Pa)"


def test_cli_from_valve_and_table(capsys):
    assert main(["linearize", "--from-valve", "--json", "--Ts", "4 ms", "--scheme", "paper"]) == 0
    out = json.loads(capsys.readouterr().out)
    op = out["operating_point"]
    assert op["source"] == "valve"
    assert op["QL_hat"] == pytest.approx(QL_HAT, rel=0.02)
    assert op["C_q"] == pytest.approx(CQ, rel=0.02)
    assert out["discrete"]["scheme"] == "paper" and out["discrete"]["Ts"] == pytest.approx(0.004)
    assert main(["linearize", "--u-hat", "20", "--pL-hat", "25", "--from-valve"]) == 0
    text = capsys.readouterr().out
    assert "u_hat   = 20 %" in text and "pL_hat  = 25 bar" in text and "computed" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--u-hat", "0"], "u_hat > 0"),
        (["--pL-hat", "55"], "p_S = 55 bar"),
        (["--u-hat", "20"], "--from-valve"),
        (["--Ts", "-1"], "Ts"),
        (["--pL-hat", "20 m"], "pressure"),
    ],
)
def test_cli_errors(capsys, argv, message):
    assert main(["linearize", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pgnn-fit: error:") and message in err


# ---- acceptance 5: Fig. 5 analogue ----------------------------------------------------------------
def test_fig5_analogue(paper, tmp_path):
    from pgnn_casadi.plots.reduce import PAPER_FORCE_ERRORS, fig5_analogue

    res = fig5_analogue(paper, tmp_path, duration=0.06)
    assert res.path.is_file() and res.path.parent == tmp_path
    assert 5_000 < res.path.stat().st_size < 300_000
    assert res.paper_error_pct == PAPER_FORCE_ERRORS == (45.0, 33.0, 20.0)
    e = res.errors
    print(
        "\nFig. 5 analogue force errors (%, u = 7/14/28 %):",
        {k: [round(x, 1) for x in v] for k, v in e.items()},
        "paper:",
        PAPER_FORCE_ERRORS,
    )
    assert res.force_error_pct == e["assumptions"]
    # the material that matches the reduction's assumptions: within 30 %
    assert all(abs(x) < 30 for x in e["assumptions"])
    # the paper's material (F_yield = 4000 N) breaks Eq. 25 as printed (constant dropped) ...
    assert all(x < -50 for x in e["paper_material"])
    # ... and keeping the integration constant recovers the force to a few %
    assert all(abs(x) < 10 for x in e["paper_material_yield_offset"])
    # the force can be close while the load pressure is far off (unequal areas, Eq. 22)
    assert np.all(np.abs(res.comparisons["assumptions"].pL_error_pct) > 100)
    pm = res.comparisons["paper_material"]
    Abar = 0.5 * (AA + AB)
    eq22_err = 100 * (pm.pL_full[:, -1] * Abar - pm.F_act_full[:, -1]) / pm.F_act_full[:, -1]
    assert np.all((eq22_err > -35) & (eq22_err < -25))  # the paper's "nearly 30 %" (Fig. 13)
    # the reduced responses are the exact solution of Eqs. 29-30: check one against scipy
    from scipy.integrate import solve_ivp

    c = res.comparisons["assumptions"]
    m = c.model

    def rhs(t, x):
        return [-m.C1 * x[0] - m.C3 * x[1] + m.C2 * 14.0 + m.C7, m.C5 * x[0] - m.C4 * x[1] - m.C6]

    sol = solve_ivp(rhs, (0, c.t[-1]), [c.pL_reduced[1, 0], 0.0], t_eval=c.t, rtol=1e-10, atol=1e-6, method="LSODA")
    np.testing.assert_allclose(c.pL_reduced[1], sol.y[0], rtol=1e-5, atol=50.0)


def test_compare_step_responses_rejects_bad_openings(paper):
    from pgnn_casadi.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="openings"):
        compare_step_responses(paper, openings=(0.0,))
