"""Tests of the discrete inverse (Eqs. 46-50), the regressor builder and the LS identification.

References: Eq. 47 and the reference-values note typed by hand; Eq. 46 and the half-sample shift
applied to sequences directly (no polynomials); the continuous Eq. 35 simulated finely with scipy
under a zero-order-held input.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from pgnn_casadi.errors import ConfigurationError, IdentificationError, StabilityError
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import (
    DEFAULT_TS,
    REGRESSOR,
    DiscreteInverse,
    InverseScheme,
    ReducedModel,
    identify_theta,
    identify_theta_from_trajectory,
    regressor_matrix,
)
from pgnn_casadi.sim import Trajectory

TS = 0.004


@pytest.fixture(scope="module")
def model():
    return ReducedModel.from_parameters(paper_parameters())


def hand_consistent(A1, A0, B1, B0, C, Ts):
    """The reference-values note: shift on the output side only."""
    A = [1 + A1 * Ts + A0 * Ts**2, -1 + A0 * Ts**2, -1 - A1 * Ts, 1.0]
    B = [2 * Ts * B1 + 2 * Ts**2 * B0, -2 * Ts * B1]
    return np.array(A), np.array(B), 2 * Ts**2 * C


def hand_paper(A1, A0, B1, B0, C, Ts):
    """Eq. 47 exactly as printed."""
    A = [1 + A1 * Ts + A0 * Ts**2, -1 + A1 * Ts + A0 * Ts**2, -1 - A1 * Ts + A0 * Ts**2, 1 - A1 * Ts + A0 * Ts**2]
    B = [2 * Ts * B1 + 2 * Ts**2 * B0, -2 * Ts * B1]
    return np.array(A), np.array(B), 2 * Ts**2 * C


def hand_theta(A, B, D):
    """Eq. 48 solved for u[k] by hand."""
    return np.array([A[0], A[1], A[2], A[3], -B[1], -D]) / B[0]


def coeffs(m):
    return {"A1": m.A1, "A0": m.A0, "B1": m.B1, "B0": m.B0, "C": m.C}


# ---- acceptance 3 ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("scheme", "hand"), [(InverseScheme.CONSISTENT, hand_consistent), (InverseScheme.PAPER, hand_paper)]
)
def test_coefficients_and_theta_match_hand_derivation(model, scheme, hand):
    inv = DiscreteInverse.from_reduced(model, Ts=TS, scheme=scheme)
    A, B, D = hand(Ts=TS, **coeffs(model))
    np.testing.assert_allclose(inv.A_prime, A, rtol=1e-12)
    np.testing.assert_allclose(inv.B_prime, B, rtol=1e-12)
    assert inv.D_prime == pytest.approx(D, rel=1e-12)
    np.testing.assert_allclose(inv.theta_phy, hand_theta(A, B, D), rtol=1e-12)
    assert inv.regressor == REGRESSOR
    assert inv.u_pole == pytest.approx(1 / (1 + TS * model.C4), rel=1e-12)


def test_consistent_scheme_is_eq46_with_the_output_shifted(model):
    # apply Eq. 46 (times Ts^2) and the half-sample shift directly to random sequences
    rng = np.random.default_rng(1)
    pL = rng.normal(2e6, 3e5, 50)
    u = rng.normal(14, 3, 50)
    m = model

    def lhs(k):  # Ts^2 (pL'' + A1 pL' + A0 pL) with backward differences at k
        return pL[k] - 2 * pL[k - 1] + pL[k - 2] + m.A1 * TS * (pL[k] - pL[k - 1]) + m.A0 * TS**2 * pL[k]

    def rhs(k):  # Ts^2 (B1 u' + B0 u + C)
        return m.B1 * TS * (u[k] - u[k - 1]) + m.B0 * TS**2 * u[k] + m.C * TS**2

    inv = DiscreteInverse.from_reduced(m, Ts=TS)
    for k in range(3, 48):
        shifted = 2 * (0.5 * (lhs(k + 1) + lhs(k))) - 2 * rhs(k)  # (z+1)/2 on the output only, x2
        eq48 = inv.A_prime @ [pL[k + 1], pL[k], pL[k - 1], pL[k - 2]] - inv.B_prime @ [u[k], u[k - 1]] - inv.D_prime
        assert eq48 == pytest.approx(shifted, rel=1e-9, abs=1e-9 * abs(lhs(k)))
    un = DiscreteInverse.from_reduced(m, Ts=TS, scheme=InverseScheme.UNSHIFTED)
    for k in range(3, 48):
        eq46 = un.A_prime @ [pL[k + 1], pL[k], pL[k - 1], pL[k - 2]] - un.B_prime @ [u[k], u[k - 1]] - un.D_prime
        assert eq46 == pytest.approx(lhs(k) - rhs(k), rel=1e-9, abs=1e-9 * abs(lhs(k)))
    assert un.A_prime[0] == 0.0


def test_steady_state_gains(model):
    gain = model.B0 / model.A0
    cons = DiscreteInverse.from_reduced(model, Ts=TS)
    paper = DiscreteInverse.from_reduced(model, Ts=TS, scheme=InverseScheme.PAPER)
    un = DiscreteInverse.from_reduced(model, Ts=TS, scheme=InverseScheme.UNSHIFTED)
    assert cons.steady_state_gain == pytest.approx(gain, rel=1e-9)
    assert cons.steady_state_offset == pytest.approx(model.C / model.A0, rel=1e-9)
    assert un.steady_state_gain == pytest.approx(gain, rel=1e-9)
    # Eq. 47 as printed: sum A' = 4 A0 Ts^2 instead of 2 A0 Ts^2 -> half the gain
    assert paper.A_prime.sum() == pytest.approx(4 * model.A0 * TS**2, rel=1e-12)
    assert cons.A_prime.sum() == pytest.approx(2 * model.A0 * TS**2, rel=1e-12)
    assert paper.steady_state_gain == pytest.approx(0.5 * gain, rel=1e-9)
    # and the inverse itself: a constant pL gives the u of Eq. 35's steady state (consistent only)
    u_true = 14.0
    pL_ss = (model.B0 * u_true + model.C) / model.A0
    u_c = cons.run(np.full(60, pL_ss), u_init=0.0)
    assert u_c[-2] == pytest.approx(u_true, rel=1e-9)
    u_p = paper.run(np.full(60, pL_ss), u_init=0.0)
    assert abs(u_p[-2] - u_true) > 5.0


def test_default_ts_and_function(model):
    inv = DiscreteInverse.from_reduced(model)
    assert inv.Ts == DEFAULT_TS == 0.004 and inv.scheme is InverseScheme.CONSISTENT
    f = inv.function()
    phi = np.array([2.1e6, 2.0e6, 1.9e6, 1.85e6, 13.0, 1.0])
    assert float(f(phi[:4], phi[4])) == pytest.approx(inv.evaluate(phi), rel=1e-12)
    with pytest.raises(ValueError):
        inv.theta_phy[0] = 1.0  # read-only


def test_stability_errors():
    # B0 Ts / B1 < -2 ... gives |u_pole| = |B1 / (B1 + Ts B0)| > 1
    with pytest.raises(StabilityError, match="u_pole"):
        DiscreteInverse.from_coefficients(A1=700.0, A0=1e6, B1=1e8, B0=-0.75e8 / TS, C=0.0, Ts=TS)
    with pytest.raises(StabilityError, match="unstable"):
        DiscreteInverse.from_theta([1e-5, 0, 0, 0, 1.2, 0.0], Ts=TS)
    with pytest.raises(ConfigurationError, match="Ts"):
        DiscreteInverse.from_coefficients(A1=1.0, A0=1.0, B1=1.0, B0=1.0, C=0.0, Ts=0.0)


# ---- acceptance 4: reconstruction of u from the continuous Eq. 35 --------------------------------
def simulate_eq35_zoh(m, u, Ts, *, sub=40):
    """Eq. 35 (observable canonical form) on a grid Ts/sub under a ZOH u, from equilibrium."""
    A = np.array([[-m.A1, 1.0], [-m.A0, 0.0]])
    B = np.array([[m.B1, 0.0], [m.B0, m.C]])
    Cm = np.array([[1.0, 0.0]])
    n = u.size
    t = np.arange(n * sub) * Ts / sub
    U = np.column_stack([np.repeat(u, sub), np.ones(n * sub)])
    x0 = -np.linalg.solve(A, B @ [u[0], 1.0])
    _, y, _ = signal.lsim((A, B, Cm, np.zeros((1, 2))), U, t, X0=x0, interp=False)
    return y[::sub]


def test_reconstruction_with_and_without_shift(model):
    n = 500  # 2 s at 250 Hz
    t = np.arange(n) * TS
    u = 14 + 4 * np.sin(2 * np.pi * 1.5 * t) + 2 * np.sin(2 * np.pi * 3.7 * t + 0.4)  # smooth
    pL = simulate_eq35_zoh(model, u, TS)
    assert pL[0] == pytest.approx((model.B0 * u[0] + model.C) / model.A0, rel=1e-9)
    reg = regressor_matrix(pL, u)
    err = {}
    for scheme in (InverseScheme.CONSISTENT, InverseScheme.UNSHIFTED, InverseScheme.PAPER):
        inv = DiscreteInverse.from_reduced(model, Ts=TS, scheme=scheme)
        one_step = inv.evaluate(reg.phi) - reg.target
        rec = inv.run(pL, u_init=u[1])[2:-1] - u[2:-1]
        err[scheme.value] = (float(np.sqrt(np.mean(one_step**2))), float(np.sqrt(np.mean(rec**2))))
    print(
        "\nreconstruction RMS error of u (%), (one-step, recursive):",
        {k: tuple(round(x, 4) for x in v) for k, v in err.items()},
    )
    assert err["consistent"][0] < err["unshifted"][0]
    assert err["consistent"][1] < err["unshifted"][1]
    assert err["consistent"][1] < 0.1 * np.std(u)  # below 10 % of the excitation
    assert err["paper"][1] > 10 * err["consistent"][1]  # the halved gain shows


# ---- regressors and LS ---------------------------------------------------------------------------
def test_regressor_alignment_and_mask():
    pL = np.arange(10.0) * 100
    u = np.arange(10.0)
    r = regressor_matrix(pL, u)
    assert r.k.tolist() == list(range(2, 9))
    for row, k, y in zip(r.phi, r.k, r.target, strict=True):
        assert row.tolist() == [pL[k + 1], pL[k], pL[k - 1], pL[k - 2], u[k - 1], 1.0]
        assert y == u[k]
    valid = np.ones(10, dtype=bool)
    valid[5] = False  # rows k = 4..7 need sample 5 (k-2 .. k+1)
    rm = regressor_matrix(pL, u, valid=valid)
    assert rm.k.tolist() == [2, 3, 8]
    with pytest.raises(ConfigurationError, match="same length"):
        regressor_matrix(pL, u[:-1])
    with pytest.raises(ConfigurationError, match="NaN"):
        regressor_matrix(np.r_[pL[:-1], np.nan], u)


def test_ls_recovers_theta_exactly_from_consistent_data(model):
    inv = DiscreteInverse.from_reduced(model, Ts=TS)
    rng = np.random.default_rng(7)
    pL = 2e6 + np.cumsum(rng.normal(0, 2e4, 400))
    u = inv.run(pL, u_init=14.0)
    fit = identify_theta(pL[1:-1], u[1:-1], Ts=TS)
    np.testing.assert_allclose(fit.theta_phy, inv.theta_phy, rtol=1e-7)
    assert fit.inverse.scheme is InverseScheme.IDENTIFIED
    assert fit.rms < 1e-8 and fit.n_rows == 398 - 3


def test_ls_on_simulated_eq35_beats_the_derived_theta(model):
    rng = np.random.default_rng(3)
    n = 750
    t = np.arange(n) * TS
    u = 14 + sum(
        a * np.sin(2 * np.pi * f * t + ph)
        for a, f, ph in zip(rng.uniform(0.5, 2, 6), rng.uniform(0.3, 12, 6), rng.uniform(0, 6, 6), strict=True)
    )
    pL = simulate_eq35_zoh(model, u, TS)
    pL_noisy = pL + rng.normal(0, 500.0, n)  # 5 mbar sensor noise
    fit = identify_theta(pL_noisy, u, Ts=TS)
    reg = regressor_matrix(pL_noisy, u)
    derived = DiscreteInverse.from_reduced(model, Ts=TS)
    rms_derived = float(np.sqrt(np.mean((derived.evaluate(reg.phi) - reg.target) ** 2)))
    assert fit.rms <= rms_derived
    assert abs(fit.inverse.u_pole) < 1
    assert fit.theta_std.shape == (6,) and np.all(fit.theta_std > 0)


def test_ls_errors():
    with pytest.raises(IdentificationError, match="rows"):
        identify_theta(np.ones(10), np.ones(10), Ts=TS)
    with pytest.raises(IdentificationError, match="rank"):
        identify_theta(np.full(100, 2e6), np.full(100, 14.0), Ts=TS)


def test_identify_from_trajectory_uses_positive_speed_only(model):
    inv = DiscreteInverse.from_reduced(model, Ts=TS)
    rng = np.random.default_rng(11)
    n = 300
    pL = 2e6 + np.cumsum(rng.normal(0, 2e4, n))
    u = inv.run(pL, u_init=14.0)
    u[0], u[-1] = 14.0, 14.0
    v = np.full(n, 0.04)
    v[100:140] = -0.04
    u[100:140] = 0.0  # garbage while retracting: must be excluded
    pB = np.full(n, 5e5)
    tr = Trajectory.from_si(np.arange(n) * TS, {"u": u, "pA": pL + pB, "pB": pB, "v": v})
    fit = identify_theta_from_trajectory(tr)
    # rows near the retracting part and the ends (u[0], u[-1] are not from the recursion) drop out
    assert fit.rms < 1e-6
    np.testing.assert_allclose(fit.theta_phy, inv.theta_phy, rtol=1e-5)
    assert fit.inverse.Ts == pytest.approx(TS, rel=1e-9)
    with pytest.raises(IdentificationError, match="v_mm_s"):
        identify_theta_from_trajectory(Trajectory.from_si(tr.t, {"u": u, "pA": pL, "pB": pB}))


# ----------------------------------------------------------------------------- imposed speed (rig)
def _rig_model(speed: float = 0.040):
    from pgnn_casadi.reduce import ImposedSpeedModel

    return ImposedSpeedModel.from_parameters(paper_parameters(), speed=speed)


def test_imposed_speed_model_coefficients_by_hand() -> None:
    """Table 1/3 values by hand: k = 4 beta / V_t, a = k C_qp, b = k C_q, c = k (Q^ - C_q u^ + C_qp p^ - A v)."""
    m = _rig_model()
    lpm, bar = 1e-3 / 60.0, 1e5
    V_t = 2.136283e-4 + 1.089504e-4
    A_bar = (1257e-6 + 616e-6) / 2.0
    k = 4.0 * 1.5e9 / V_t
    C_q, C_qp, Q_hat = 0.286634 * lpm, 0.019195 * lpm / bar, 3.37 * lpm
    assert m.a == pytest.approx(k * C_qp, rel=1e-4)
    assert m.b == pytest.approx(k * C_q, rel=1e-4)
    assert m.c == pytest.approx(k * (Q_hat - C_q * 14.0 + C_qp * 20e5 - A_bar * 0.040), rel=1e-4)
    # steady opening: the flow that moves the piston at 40 mm/s plus the pressure-dependent loss
    pL = 3000.0 / A_bar
    u = (A_bar * 0.040 + C_qp * pL - Q_hat + C_q * 14.0 - C_qp * 20e5) / C_q
    assert float(m.steady_opening(pL)) == pytest.approx(u, rel=1e-4)
    # the rhs Function is written from the physical values: its AD Jacobians give -a and b
    import casadi as ca

    f = m.rhs_function()
    pLs, us = ca.SX.sym("pL"), ca.SX.sym("u")
    jac = ca.Function("j", [pLs, us], [ca.jacobian(f(pLs, us), pLs), ca.jacobian(f(pLs, us), us)])
    da, db = (float(v) for v in jac(1e6, 10.0))
    assert da == pytest.approx(-m.a, rel=1e-12) and db == pytest.approx(m.b, rel=1e-12)
    assert float(f(0.0, 0.0)) == pytest.approx(m.c, rel=1e-12)


def test_imposed_speed_inverse_recovers_zoh_input_of_the_exact_model() -> None:
    """The first-order model sampled exactly (ZOH, matrix exponential by hand): the consistent
    inverse recovers the opening to a small fraction of its swing, better than the unshifted one."""
    m = _rig_model()
    Ts = 0.004
    rng = np.random.default_rng(7)
    n = 600
    u = 11.0 + np.cumsum(rng.normal(0.0, 0.15, n))  # a random walk of openings, held per sample
    e = np.exp(-m.a * Ts)
    pL = np.empty(n + 1)
    pL[0] = (m.b * u[0] + m.c) / m.a
    for k in range(n):  # exact discretisation of pL' = -a pL + b u + c under ZOH
        pL[k + 1] = e * pL[k] + (1.0 - e) / m.a * (m.b * u[k] + m.c)
    errs = {}
    for scheme in (InverseScheme.CONSISTENT, InverseScheme.UNSHIFTED):
        inv = DiscreteInverse.from_imposed_speed(m, Ts=Ts, scheme=scheme)
        assert inv.u_pole == 0.0 and inv.theta_phy[3] == 0.0 and inv.theta_phy[4] == 0.0
        ks = np.arange(2, n)
        phi = np.column_stack([pL[ks + 1], pL[ks], pL[ks - 1], pL[ks - 2], u[ks - 1], np.ones(ks.size)])
        errs[scheme] = np.max(np.abs(phi @ inv.theta_phy - u[ks]))
    assert errs[InverseScheme.CONSISTENT] < 0.02 * np.ptp(u)
    assert errs[InverseScheme.CONSISTENT] < errs[InverseScheme.UNSHIFTED]
    # steady state: the inverse's gain is b / a (Pa per %), its opening the model's steady opening
    inv = DiscreteInverse.from_imposed_speed(m, Ts=Ts)
    assert inv.steady_state_gain == pytest.approx(m.b / m.a, rel=1e-12)
    pLs = 3.2e6
    assert float(inv.evaluate(np.array([pLs, pLs, pLs, pLs, 0.0, 1.0]))) == pytest.approx(
        float(m.steady_opening(pLs)), rel=1e-12
    )


def test_imposed_speed_refuses_the_printed_eq47_and_wrong_models() -> None:
    m = _rig_model()
    with pytest.raises(ConfigurationError, match="CONSISTENT or UNSHIFTED"):
        DiscreteInverse.from_imposed_speed(m, scheme=InverseScheme.PAPER)
    with pytest.raises(ConfigurationError, match="ImposedSpeedModel"):
        DiscreteInverse.from_imposed_speed(ReducedModel.from_parameters(paper_parameters()))
