"""Valve characteristic: acceptance check 4 (the shipped table at Table 3's operating point), the
orifice law, the table interpolation and the edge/sign conventions.

Check 4: at u = 14 %, p_L = 20 bar with the Eq. 16 pressures (p_A = (p_S + p_L)/2,
p_B = (p_S - p_L)/2), the shipped table gives Q_L and C_q = dQ_L/du within 2 % of Table 3
(3.37 L/min, 0.286634 L/min/%). C_qp = -dQ_L/dp_L comes out near 0.0496 L/min/bar, 2.6x Table 3's
0.019195: any square-root orifice law calibrated to Q_L = 3.37 L/min gives about Q_L / (4 (p_S -
p_L)/2) there (shown below), so Table 3's C_qp cannot come from a square-root valve at these
pressures; the value is recorded, not forced.
"""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import RectBivariateSpline

from pgnn_casadi.errors import ValveTableError
from pgnn_casadi.plant import BAR, LPM, PAPER_VALVE_CSV, ParameterSet, ValveCharacteristic, ValveLaw, signed_sqrt

TABLE3 = {"QL_hat": 3.37, "C_q": 0.286634, "C_qp": 0.019195}  # L/min, L/min/%, L/min/bar


def _load_flow_function(valve: ValveCharacteristic, ps: ParameterSet) -> ca.Function:
    u = ca.SX.sym("u")
    pL = ca.SX.sym("pL")
    QL = valve.load_flow(u, pL, ps.p_S, ps.p_T)
    return ca.Function(
        "load_flow", [u, pL], [QL, ca.jacobian(QL, u), -ca.jacobian(QL, pL)], ["u", "pL"], ["QL", "C_q", "C_qp"]
    )


def _header_constants() -> tuple[float, float]:
    """K (L/min/%/sqrt(bar)) and r (1/%) of the synthesised table, from its comment line."""
    text = PAPER_VALVE_CSV.read_text(encoding="utf-8")
    K = float(re.search(r"K = ([0-9.eE+-]+)", text).group(1))
    r = float(re.search(r"r = ([0-9.eE+-]+)", text).group(1))
    return K, r


# ------------------------------------------------------------------------------ check 4
def test_shipped_table_at_table3_operating_point(paper: ParameterSet) -> None:
    f = _load_flow_function(paper.valve, paper)
    u, pL = 14.0, 20.0 * BAR
    QL, Cq, Cqp = (float(a) for a in f(u, pL))
    QL_lpm, Cq_lpm, Cqp_lpm = QL / LPM, Cq / LPM, Cqp / LPM * BAR
    assert QL_lpm == pytest.approx(TABLE3["QL_hat"], rel=0.02)
    assert Cq_lpm == pytest.approx(TABLE3["C_q"], rel=0.02)
    # independent finite differences of the numeric load flow agree with the AD derivatives
    h_u, h_p = 1e-3, 1e2
    q = lambda a, b: float(f(a, b)[0])  # noqa: E731
    assert (q(u + h_u, pL) - q(u - h_u, pL)) / (2 * h_u) == pytest.approx(Cq, rel=1e-6)
    assert -(q(u, pL + h_p) - q(u, pL - h_p)) / (2 * h_p) == pytest.approx(Cqp, rel=1e-6)
    # the recorded C_qp: near 0.0496 L/min/bar, not Table 3's 0.019195
    assert Cqp_lpm == pytest.approx(0.0496, rel=0.01)
    print(
        f"paper valve at u = 14 %, p_L = 20 bar: Q_L = {QL_lpm:.5f} L/min (Table 3: 3.37), "
        f"C_q = {Cq_lpm:.6f} L/min/% (0.286634), C_qp = {Cqp_lpm:.5f} L/min/bar (0.019195)"
    )


def test_operating_point_from_the_table_formula(paper: ParameterSet) -> None:
    """Independent: the table was synthesised as Q = K (u + r u^2) sqrt(dp) (constants in its
    header); the load flow and both slopes follow in closed form at dp_A = 17.5, dp_B = 16.5 bar."""
    K, r = _header_constants()
    pS, pT, pL = paper.p_S / BAR, paper.p_T / BAR, 20.0
    a, b = pS - 0.5 * (pS + pL), 0.5 * (pS - pL) - pT  # 17.5, 16.5 bar
    g = 14.0 + r * 14.0**2
    QL = 0.5 * K * g * (np.sqrt(a) + np.sqrt(b))
    Cq = 0.5 * K * (1 + 2 * r * 14.0) * (np.sqrt(a) + np.sqrt(b))
    Cqp = K * g / 8.0 * (1 / np.sqrt(a) + 1 / np.sqrt(b))
    f = _load_flow_function(paper.valve, paper)
    got = [float(x) for x in f(14.0, 20.0 * BAR)]
    assert got[0] / LPM == pytest.approx(QL, rel=1e-5)
    assert got[1] / LPM == pytest.approx(Cq, rel=1e-5)
    assert got[2] / LPM * BAR == pytest.approx(Cqp, rel=1e-5)


def test_any_square_root_orifice_gives_the_same_c_qp(paper: ParameterSet) -> None:
    """An orifice law scaled to Q_L = 3.37 L/min at the nominal point has C_qp ~ 0.0496 too."""
    probe = ValveCharacteristic.orifice(Q_nom=40 * LPM, dp_nom=35 * BAR)
    QL = float(_load_flow_function(probe, paper)(14.0, 20 * BAR)[0])
    tuned = probe.scaled(3.37 * LPM / QL)
    QL, _, Cqp = (float(x) for x in _load_flow_function(tuned, paper)(14.0, 20 * BAR))
    assert QL / LPM == pytest.approx(3.37, rel=1e-12)
    assert Cqp / LPM * BAR == pytest.approx(0.0496, rel=0.01)


# ------------------------------------------------------------------------------ orifice law
def test_orifice_law_per_edge() -> None:
    Q_nom, dp_nom = 40 * LPM, 35 * BAR
    v = ValveCharacteristic.orifice(Q_nom=Q_nom, dp_nom=dp_nom)
    f = v.edge_flow_function()
    assert f.name() == "valve_edge" and f.name_in() == ["u_pct", "dp"] and f.name_out() == ["Q"]
    for u in (1.0, 14.0, 100.0):
        for dp in (1.0, 3.0, 20.0, 60.0):
            expected = Q_nom * u / 100 * np.sqrt(dp * BAR / dp_nom)
            assert float(f(u, dp * BAR)) == pytest.approx(expected, rel=1e-14)
            assert float(f(u, -dp * BAR)) == pytest.approx(-expected, rel=1e-14)  # sign of dp
    assert float(f(0.0, 30 * BAR)) == 0.0
    assert v.closed_at_zero


def test_signed_sqrt_blend_is_c1_and_exact_outside() -> None:
    d = 1.0 * BAR
    s = ca.SX.sym("s")
    fn = ca.Function("f", [s], [signed_sqrt(s, d), ca.jacobian(signed_sqrt(s, d), s)])
    val = lambda z: [float(a) for a in fn(z)]  # noqa: E731
    for z in (1.0001 * d, 2 * d, 50 * d):
        assert val(z)[0] == pytest.approx(np.sqrt(z), rel=1e-15)
        assert val(-z)[0] == pytest.approx(-np.sqrt(z), rel=1e-15)
    below, above = val(d * (1 - 1e-9)), val(d * (1 + 1e-9))
    assert below[0] == pytest.approx(above[0], rel=1e-8)  # value continuous at the band edge
    assert below[1] == pytest.approx(above[1], rel=1e-6)  # and slope: 1 / (2 sqrt(d))
    assert val(0.0) == [0.0, pytest.approx(1.25 / np.sqrt(d), rel=1e-14)]  # finite slope at 0
    zs = np.linspace(-d, d, 201)
    vals = np.array([val(z)[0] for z in zs])
    assert np.all(np.diff(vals) > 0)  # monotone through the band
    np.testing.assert_allclose(vals, -vals[::-1], rtol=0, atol=1e-12)  # odd


def test_orifice_validation() -> None:
    with pytest.raises(ValveTableError, match="Q_nom must be positive"):
        ValveCharacteristic.orifice(Q_nom=0.0, dp_nom=35 * BAR)
    with pytest.raises(ValveTableError, match="dp_nom must be positive"):
        ValveCharacteristic.orifice(Q_nom=1e-3, dp_nom=-1.0)


# ------------------------------------------------------------------------------ table
def _table_arrays(v: ValveCharacteristic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.array(v.u_pct), np.array(v.dp_bar), np.array(v.Q_lpm)


def test_shipped_table_layout(paper: ParameterSet) -> None:
    v = paper.valve
    assert v.law is ValveLaw.TABLE
    u, dp, Q = _table_arrays(v)
    assert u[0] == 0 and u[-1] == 100 and dp[0] == 0 and dp[-1] == 60
    assert Q.shape == (u.size, dp.size) and np.all(Q >= 0) and np.all(Q[:, 0] == 0)
    assert np.all(np.diff(Q, axis=0) >= 0) and np.all(np.diff(Q, axis=1) >= 0)  # monotone curves


def test_table_spline_reproduces_nodes_and_matches_tensor_spline(paper: ParameterSet, rng: np.random.Generator) -> None:
    """Nodes to 1 ppm of full scale (documented rank tolerance); between nodes the interpolant is
    the tensor not-a-knot cubic spline in (u, sqrt(dp)) -- here against scipy's FITPACK
    interpolating spline (s = 0, which is not-a-knot) -- and the synthesis formula."""
    v = paper.valve
    u, dp, Q = _table_arrays(v)
    f = v.edge_flow_function()
    full = Q.max()
    U, D = np.meshgrid(u, dp, indexing="ij")
    nodes = np.array(f.map(U.size)(U.ravel()[None, :], D.ravel()[None, :] * BAR)).reshape(U.shape)
    # at dp below the 1 bar blend band the table is not reproduced (by design); compare above it
    mask = D >= 1.0
    assert np.abs(nodes / LPM - Q)[mask].max() <= 1e-6 * full

    ref = RectBivariateSpline(u, np.sqrt(dp), Q, kx=3, ky=3, s=0)
    uu = rng.uniform(0.0, 100.0, 2000)
    dd = rng.uniform(1.0, 60.0, 2000)
    got = np.array(f.map(uu.size)(uu[None, :], dd[None, :] * BAR)).ravel() / LPM
    np.testing.assert_allclose(got, ref.ev(uu, np.sqrt(dd)), rtol=0, atol=2e-6 * full)
    K, r = _header_constants()
    formula = K * (uu + r * uu**2) * np.sqrt(dd)
    np.testing.assert_allclose(got, formula, rtol=1e-5, atol=1e-5)


def test_table_clamps_opening_and_extrapolates_like_an_orifice(paper: ParameterSet) -> None:
    f = paper.valve.edge_flow_function()
    assert float(f(130.0, 20 * BAR)) == float(f(100.0, 20 * BAR))
    assert float(f(14.0, 240 * BAR)) == pytest.approx(2 * float(f(14.0, 60 * BAR)), rel=1e-12)
    assert float(f(14.0, -20 * BAR)) == -float(f(14.0, 20 * BAR))  # sign follows the drop
    J = ca.Function("J", [s := ca.SX.sym("s", 2)], [ca.jacobian(paper.valve.edge_flow(s[0], s[1]), s)])
    g = np.array(J([14.0, 20 * BAR])).ravel()
    h = [1e-4, 1.0]
    fd = [
        (float(f(14.0 + h[0], 20 * BAR)) - float(f(14.0 - h[0], 20 * BAR))) / (2 * h[0]),
        (float(f(14.0, 20 * BAR + h[1])) - float(f(14.0, 20 * BAR - h[1]))) / (2 * h[1]),
    ]
    np.testing.assert_allclose(g, fd, rtol=1e-6)  # AD through the spline


def test_table_valve_is_closed_at_zero(paper: ParameterSet) -> None:
    assert paper.valve.closed_at_zero
    f = paper.valve.edge_flow_function()
    assert [float(f(0.0, dp * BAR)) for dp in (1.0, 20.0, 54.0)] == [0.0, 0.0, 0.0]


def test_chamber_flow_conventions(paper: ParameterSet) -> None:
    v = paper.valve
    ed = v.edge_flow_function()
    u, pA, pB = ca.SX.sym("u"), ca.SX.sym("pA"), ca.SX.sym("pB")
    cf = ca.Function("cf", [u, pA, pB], list(v.chamber_flows(u, pA, pB, paper.p_S, paper.p_T)))
    pS, pT = paper.p_S, paper.p_T
    QA, QB = (float(a) for a in cf(20.0, 30e5, 10e5))  # P->A, B->T
    assert QA == float(ed(20.0, pS - 30e5)) > 0 and QB == float(ed(20.0, 10e5 - pT)) > 0
    QA, QB = (float(a) for a in cf(-20.0, 30e5, 10e5))  # P->B, A->T (into A negative)
    assert QA == -float(ed(20.0, 30e5 - pT)) < 0 and QB == -float(ed(20.0, pS - 10e5)) < 0
    QA, _ = (float(a) for a in cf(20.0, 60e5, 10e5))  # p_A above p_S: back flow out of A
    assert QA < 0


def test_scaled_valve_multiplies_every_flow(paper: ParameterSet, orifice_valve: ValveCharacteristic) -> None:
    for v in (paper.valve, orifice_valve):
        f, g = v.edge_flow_function(), v.scaled(1.3).edge_flow_function()
        for u, dp in ((14.0, 20 * BAR), (60.0, 3 * BAR), (5.0, 0.4 * BAR)):
            assert float(g(u, dp)) == pytest.approx(1.3 * float(f(u, dp)), rel=1e-12)


def test_table_csv_round_trip(paper: ParameterSet, tmp_path) -> None:
    path = tmp_path / "valve.csv"
    path.write_text(paper.valve.to_csv_text(), encoding="utf-8")
    again = ValveCharacteristic.from_csv(path)
    assert (again.u_pct, again.dp_bar, again.Q_lpm) == (paper.valve.u_pct, paper.valve.dp_bar, paper.valve.Q_lpm)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("u_pct,Q_lpm\n0,0\n", r"line 1: missing column\(s\) dp_bar"),
        ("u_pct,dp_bar,Q_lpm\n0,0,0\n0,1,abc\n", r"line 3: expected three numbers"),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{u * d}\n" for u in (0, 1, 2) for d in (0, 1, 2)) + "1,1,5\n",
            r"line 11: duplicate grid point u_pct=1.0, dp_bar=1.0",
        ),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{-u * d}\n" for u in (0, 1, 2) for d in (0, 1, 2)),
            r"negative flow Q_lpm=-1.0 at u_pct=1.0, dp_bar=1.0",
        ),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{u * d}\n" for u in (0, 1, 2) for d in (1, 2, 3)),
            r"dp_bar grid must start at 0",
        ),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{u * d + 1}\n" for u in (0, 1, 2) for d in (0, 1, 2)),
            r"flow at dp_bar = 0 must be 0",
        ),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{u * d}\n" for u in (0, 1) for d in (0, 1, 2)),
            r"column u_pct has 2 distinct values; give at least 3",
        ),
        (
            "u_pct,dp_bar,Q_lpm\n" + "".join(f"{u},{d},{u * d}\n" for u in (10, 20, 30) for d in (0, 1, 2)),
            r"u_pct grid must start at 0 \(the closed valve\); it starts at 10.0",
        ),
        ("# only a header\nu_pct,dp_bar,Q_lpm\n", r"no data rows"),
    ],
)
def test_valve_table_errors(tmp_path, text: str, message: str) -> None:
    path = tmp_path / "bad_valve.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValveTableError, match=message) as exc:
        ValveCharacteristic.from_csv(path)
    assert "bad_valve.csv" in str(exc.value)


@pytest.mark.parametrize("axis", ["u", "dp"])
def test_three_point_axis_is_the_not_a_knot_spline(tmp_path, axis: str) -> None:
    """Three points on an axis (the documented minimum): the not-a-knot spline through three points
    is their parabola, so a flow exactly linear in u (or in sqrt(dp)) is reproduced between nodes."""
    us = (0.0, 50.0, 100.0) if axis == "u" else tuple(range(0, 101, 10))
    dps = (0.0, 25.0, 100.0) if axis == "dp" else (0.0, 1.0, 4.0, 9.0, 25.0, 49.0, 100.0)
    rows = "".join(f"{u},{d},{0.08 * u * d**0.5!r}\n" for u in us for d in dps)
    path = tmp_path / "three.csv"
    path.write_text("u_pct,dp_bar,Q_lpm\n" + rows, encoding="utf-8")
    f = ValveCharacteristic.from_csv(path).edge_flow_function()
    for u, d in ((10.0, 40.0), (73.0, 4.0), (35.0, 81.0)):
        assert float(f(u, d * BAR)) / LPM == pytest.approx(0.08 * u * d**0.5, rel=1e-9)


def test_table_files_with_bom_or_another_encoding(tmp_path) -> None:
    rows = "".join(f"{u},{d},{u * d}\n" for u in (0, 1, 2) for d in (0, 1, 2))
    bom = tmp_path / "excel.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + ("u_pct,dp_bar,Q_lpm\n" + rows).encode())
    assert ValveCharacteristic.from_csv(bom).u_pct == (0.0, 1.0, 2.0)  # "CSV UTF-8" with its BOM
    latin = tmp_path / "latin.csv"
    latin.write_bytes(("# Durchfluss bei 50 \u00b0C\nu_pct,dp_bar,Q_lpm\n" + rows).encode("latin-1"))
    with pytest.raises(ValveTableError, match=r"latin.csv: not UTF-8 text \(byte 0xb0"):
        ValveCharacteristic.from_csv(latin)


def test_dp_smooth_must_be_positive(tmp_path) -> None:
    from pgnn_casadi.errors import ParameterError
    from pgnn_casadi.plant import load_parameters

    for bad in ("-1 bar", "0 bar"):
        p = tmp_path / "p.toml"
        p.write_text(
            f'base = "paper"\n[valve]\nlaw = "orifice"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\ndp_smooth = "{bad}"\n',
            encoding="utf-8",
        )
        with pytest.raises(ParameterError, match="dp_smooth"):
            load_parameters(p)
