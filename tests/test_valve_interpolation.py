"""The valve table's second interpolant: piecewise linear in the table's own axes (u, dp).

Checked against scipy's ``RegularGridInterpolator`` (an independent bilinear interpolation), on the
shipped table and on a table with a spool overlap, and through the parameter file.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from pgnn_casadi.errors import ParameterError
from pgnn_casadi.plant import (
    BAR,
    LPM,
    ValveCharacteristic,
    ValveInterpolation,
    load_parameters,
    paper_valve,
    write_parameter_file,
)


def _overlap_valve() -> ValveCharacteristic:
    u = (0, 0.8, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 18, 20, 25, 30, 40, 50, 60, 70, 80, 90, 100)
    dp = (0, 0.5, 1, 2, 3, 5, 7.5, 10, 15, 20, 25, 30, 40, 50, 60)
    w = np.maximum(np.asarray(u, float) - 0.8, 0.0)[:, None]
    Q = 0.0472497 * (w + 0.0168381 * w * w) * np.sqrt(np.asarray(dp, float))[None, :]
    return ValveCharacteristic.from_table(u, dp, Q, source="overlap")


@pytest.mark.parametrize("make", [paper_valve, _overlap_valve], ids=["paper", "overlap"])
def test_linear_interpolation_is_bilinear_in_u_and_dp(make, rng: np.random.Generator) -> None:
    spline = make()
    linear = dataclasses.replace(spline, interpolation=ValveInterpolation.LINEAR)
    ref = RegularGridInterpolator((np.array(spline.u_pct), np.array(spline.dp_bar)), np.array(spline.Q_lpm))
    f_lin = linear.edge_flow_function()
    f_spl = spline.edge_flow_function()
    # outside the 1 bar laminar band around dp = 0, where both laws are exact
    u = rng.uniform(0.0, 100.0, 400)
    dp = rng.uniform(1.0, spline.dp_bar[-1], 400)
    got = np.array([float(f_lin(a, b * BAR)) for a, b in zip(u, dp, strict=True)]) / LPM
    want = ref(np.column_stack([u, dp]))
    scale = float(np.max(spline.Q_lpm))
    # to the 1 ppm of full scale at which the table's separable form is truncated (rounded tables)
    assert np.max(np.abs(got - want)) < 1e-6 * scale
    # the flow is odd in dp
    assert float(f_lin(u[0], -dp[0] * BAR)) == pytest.approx(-got[0] * LPM, rel=1e-14)
    # both interpolants pass through the table's points, and differ between them
    for i, j in [(5, 6), (10, 9), (14, 12)]:
        q = spline.Q_lpm[i][j]
        args = (spline.u_pct[i], spline.dp_bar[j] * BAR)
        assert float(f_lin(*args)) / LPM == pytest.approx(q, abs=1e-6 * scale)
        assert float(f_spl(*args)) / LPM == pytest.approx(q, abs=1e-6 * scale)
    mid = (0.5 * (spline.u_pct[10] + spline.u_pct[11]), 0.5 * (spline.dp_bar[5] + spline.dp_bar[6]) * BAR)
    assert float(f_lin(*mid)) < float(f_spl(*mid))  # flow is concave in dp: the chord lies below
    assert not linear.rings_negative


def test_parameter_file_interpolation_key(tmp_path) -> None:
    (tmp_path / "valve.csv").write_text(paper_valve().to_csv_text(), encoding="utf-8")
    base = 'base = "paper"\n[valve]\ntable = "valve.csv"\n'
    (tmp_path / "lin.toml").write_text(base + 'interpolation = "linear"\n', encoding="utf-8")
    ps = load_parameters(tmp_path / "lin.toml")
    assert ps.valve.interpolation is ValveInterpolation.LINEAR
    assert "linearly" in ps.valve.describe()
    (tmp_path / "spl.toml").write_text(base, encoding="utf-8")
    assert load_parameters(tmp_path / "spl.toml").valve.interpolation is ValveInterpolation.SPLINE
    # written and read back
    write_parameter_file(ps, tmp_path / "out.toml")
    assert load_parameters(tmp_path / "out.toml").valve.interpolation is ValveInterpolation.LINEAR
    (tmp_path / "bad.toml").write_text(base + 'interpolation = "cubic"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=r"bad\.toml.*interpolation = 'cubic'.*'spline' or 'linear'"):
        load_parameters(tmp_path / "bad.toml")
    orifice = 'base = "paper"\n[valve]\nlaw = "orifice"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\n'
    (tmp_path / "orifice.toml").write_text(orifice + 'interpolation = "linear"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match="interpolation applies to a table"):
        load_parameters(tmp_path / "orifice.toml")


def test_table_check_widens_the_intervals_by_the_interpolation_shift() -> None:
    """Logs of a valve that interpolates its table linearly, fitted with the default spline: the
    bias is the table's, the noise interval of F_c0 excludes the truth, the reported interval
    (widened by the shift) contains it, and the shift is what an independent fit with the linear
    interpolant moves the estimates by."""
    from pgnn_casadi.identify import FitOptions, IdentificationJob, identify, make_experiment
    from pgnn_casadi.plant import FreeCylinder, paper_parameters
    from pgnn_casadi.sim import SimulationSettings, Simulator

    ps = paper_parameters()
    lin = ps.replace(valve=dataclasses.replace(ps.valve, interpolation=ValveInterpolation.LINEAR))
    cfg = FreeCylinder(lin)
    sim = Simulator(cfg, SimulationSettings(fs=500.0, max_step=2.5e-4, error_control=None))
    exps = []
    for k, amp in enumerate((5.0, 9.0, -7.0, 14.0)):
        log = sim.run({"u": np.r_[np.zeros(5), np.full(145, amp)]}, x0=cfg.state(x=-0.15 if amp > 0 else 0.15))
        exps.append(
            make_experiment(
                log,
                name=f"s{k}",
                fit=("v_mm_s", "pA_bar", "pB_bar"),
                noise={"v_mm_s": 2e-5, "pA_bar": 5e2, "pB_bar": 5e2},
            )
        )
    truth = {"sigma": ps.sigma, "F_c0": ps.F_c0}
    opts = FitOptions(jit=False, max_step=2.5e-4)
    job = IdentificationJob.build(ps, ["sigma", "F_c0"], exps, initial={"sigma": 1500.0, "F_c0": 300.0}, options=opts)
    res = identify(job)
    assert res.converged
    lo, hi = res.ci95_noise["F_c0"]
    assert not lo <= truth["F_c0"] <= hi  # the table's bias is not noise
    ref = identify(dataclasses.replace(job, params=lin, options=dataclasses.replace(opts, table_check=False)))
    assert ref.valve_table_shift == {}
    for n in res.names:
        lo, hi = res.ci95[n]
        assert lo <= truth[n] <= hi
        shift = res.valve_table_shift[n]
        assert shift == pytest.approx(ref.estimates[n] - res.estimates[n], rel=1e-3)
        assert res.ci95[n][1] - res.ci95_noise[n][1] == pytest.approx(abs(shift), rel=1e-9)
    doc = res.to_json()
    assert set(doc["valve_table_shift"]) == set(res.names) and "ci95_noise" in doc
    assert ref.to_json()["valve_table_shift"] is None
