"""The valve table of a foreign rig (spool overlap) as the identification sees it."""

from __future__ import annotations

import numpy as np

from pgnn_casadi.plant import ValveCharacteristic, paper_valve


def _overlap_table(tmp_path):
    """A datasheet table with 0.8 % overlap: no flow up to 0.8 %, then a progressive rise."""
    u = (0, 0.8, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 18, 20, 25, 30, 40, 50, 60, 70, 80, 90, 100)
    dp = (0, 0.5, 1, 2, 3, 5, 7.5, 10, 15, 20, 25, 30, 40, 50, 60)
    lines = ["u_pct,dp_bar,Q_lpm"]
    for ui in u:
        w = max(ui - 0.8, 0.0)
        for d in dp:
            lines.append(f"{ui:g},{d:g},{0.0472497 * (w + 0.0168381 * w * w) * np.sqrt(d):.6f}")
    path = tmp_path / "valve.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return ValveCharacteristic.from_csv(path)


def test_a_spline_through_a_spool_overlap_never_flows_backwards(tmp_path):
    """The cubic spline rings below zero inside the overlap (an edge flowing against its pressure
    drop pushed a piston at rest backwards at every valve opening); it is clipped at zero there,
    and equals the exact table at its grid points."""
    v = _overlap_table(tmp_path)
    assert v.rings_negative
    f = v.edge_flow_function()
    q = np.array([[float(f(u, dp * 1e5)) for u in np.linspace(0.0, 1.0, 41)] for dp in (1.0, 5.0, 40.0)])
    assert q.min() >= 0.0
    assert float(f(0.5, 40e5)) == 0.0
    w = 10.0 - 0.8
    exact = round(0.0472497 * (w + 0.0168381 * w * w) * np.sqrt(40.0), 6)
    assert abs(float(f(10.0, 40e5)) * 60000 - exact) < 1e-6 * max(max(r) for r in v.Q_lpm)  # the SVD keeps 1 ppm


def test_the_paper_valve_keeps_its_exact_spline():
    """The paper's table never dips below zero: its interpolant (and generated code) is unchanged."""
    assert not paper_valve().rings_negative
