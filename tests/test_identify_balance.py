"""The balance checks of an identification (identification guide, "Limits"): the fitted friction and
leakage against the force balance and the closed-valve pressure drift the logs measure, which the
pre-fit uses and which need no valve model.

The rigs are the toolkit's virtual rig with one effect the fitted model lacks (``VirtualRig.ideal``
plus a spool overlap, or plus hysteresis); the fits are those a user gets from the campaign's own
job. Foreign data with a right fit raise no warning (``test_identify_foreign.py``).
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from pgnn_casadi.identify import BalanceCheck, identify, load_job, make_identification_campaign, write_outputs
from pgnn_casadi.plant import ValveEffects, paper_parameters
from pgnn_casadi.sim import VirtualRig

P = paper_parameters()
WARNING = "contradicts what the logs measure"


def _fit(tmp_path, **changes):
    rig = VirtualRig.ideal(P, **changes) if changes else VirtualRig.ideal(P)
    job = load_job(make_identification_campaign(tmp_path / "campaign", seed=1, quick=True, rig=rig))
    # the valve table check is not what these tests are about (it doubles a fit's time)
    return job, identify(job, options=dataclasses.replace(job.options, table_check=False))


def _checks(res) -> dict[str, BalanceCheck]:
    return {c.balance.value: c for c in res.balance_checks}


def test_a_fit_of_the_model_s_own_rig_agrees_with_both_balances(tmp_path):
    """The ideal preset is the fitted model: both balances within a few percent of the pre-fit's."""
    _, res = _fit(tmp_path)
    c = _checks(res)
    assert {"force", "leakage"} <= set(c) <= {"force", "stribeck", "leakage"}
    assert all(x.ratio < 1.2 for x in c.values()), c
    assert not any(WARNING in w for w in res.warnings)


def test_a_spool_overlap_the_model_lacks_is_caught_by_both_balances(tmp_path):
    """A 1 % spool overlap (not in the fitted valve) bends the simulation fit's friction and leakage
    far off the truth; the force balance and the rests' drift, which need no valve, still give them,
    and the result says the fit contradicts them (warning, report, params.json)."""
    job, res = _fit(tmp_path, valve=ValveEffects(overlap_pct=1.0))
    truth = {n: getattr(P, n) for n in ("sigma", "F_c0", "C_i")}
    assert abs(res.estimates["sigma"] / truth["sigma"] - 1) > 0.3  # the simulation fit is far off ...
    for n, v in truth.items():  # ... where the pre-fit is not
        assert abs(res.prefit.values[n] / v - 1) < 0.02, (n, res.prefit.values[n], v)
    c = _checks(res)
    assert c["force"].contradicts and c["leakage"].contradicts, c
    (w,) = [w for w in res.warnings if WARNING in w]
    assert "force balance" in w and "pressure drift" in w and "overlap" in w and "Stribeck pair drifted" not in w
    assert all(f"{n} " in w.split("Fitted against pre-fit:")[1] for n in ("sigma", "F_c0", "C_i"))
    out = write_outputs(res, tmp_path / "fit", job=job)
    doc = json.loads((out / "params.json").read_text())
    force = doc["prefit"]["balance_checks"]["force"]
    assert set(force) == {"samples", "rms_fitted", "rms_prefit", "unit", "ratio", "reference", "contradicts"}
    assert force["contradicts"] is True and force["unit"] == "N"
    report = (out / "report.md").read_text()
    assert "Balance check (force)" in report and "Balance check (leakage)" in report and "**contradicts**" in report
    assert "| v (mm/s) | data F_f (N) | pre-fit F_f (N) | fitted F_f (N) | samples |" in report


@pytest.mark.slow
def test_rests_the_leakage_alone_does_not_explain_judge_nothing(tmp_path):
    """With valve hysteresis the valve is not quite closed in the rests: the pre-fit's own leakage
    leaves several times the noise there, so the leakage balance is no reference (its fitted C_i is
    right) and only the force balance speaks."""
    _, res = _fit(tmp_path, valve=ValveEffects(hysteresis_pct=0.3))
    c = _checks(res)
    assert not c["leakage"].reference and not c["leakage"].contradicts
    assert c["leakage"].rms_prefit > 2.0
    assert abs(res.estimates["C_i"] / P.C_i - 1) < 0.05
    (w,) = [w for w in res.warnings if WARNING in w]
    assert "pressure drift" not in w and "C_i " not in w  # no pre-fit leakage to offer


def test_a_drifted_stribeck_pair_is_told_from_a_valve_mismatch():
    """Foreign step campaigns where F_s0 drifted along its valley (study seeds 17, 20, 24: F_s0 +660
    to +2072 %, sigma and F_c0 within 0.7 %): only the samples in the Stribeck range contradict the
    fitted law; the warning says so and does not blame the valve. Built from a pre-fit's samples and
    the fitted values of steps seed 20 (no fit needed)."""
    import numpy as np

    from pgnn_casadi.identify import Balance, PreFit, balance_checks
    from pgnn_casadi.identify._fit import _balance_warnings
    from pgnn_casadi.identify._prefit import friction_law

    rng = np.random.default_rng(20)
    pre_law = {"sigma": 1565.0, "F_c0": 384.1, "F_s0": 223.1, "c_s": 5.292e-4}
    fitted = {"sigma": 1571.0, "F_c0": 385.6, "F_s0": 3665.0, "c_s": 8.773e-4, "C_i": 1e-12, "C_e": 0.0}
    v = np.concatenate([rng.uniform(0.5e-3, 6e-3, 300), rng.uniform(10e-3, 80e-3, 3000)])
    v *= rng.choice([-1.0, 1.0], v.size)
    F = friction_law(v, pre_law) + rng.normal(0.0, 30.0, v.size)
    pre = PreFit(dict(pre_law), {}, v.size, 30.0, friction_data=(v, F, pre_law))
    checks = {c.balance: c for c in balance_checks(pre, fitted)}
    assert not checks[Balance.FORCE].contradicts and checks[Balance.STRIBECK].contradicts, checks
    (w,) = _balance_warnings(tuple(checks.values()), pre, fitted, ("sigma", "F_c0", "F_s0", "c_s"))
    assert "Stribeck pair drifted" in w and "F_s0 3665" in w and "valve" not in w.split("Stribeck range")[1]
    assert "the fitted sigma and F_c0 agree" in w
    # without a check above the Stribeck range the warning claims nothing about sigma and F_c0
    (w,) = _balance_warnings((checks[Balance.STRIBECK],), pre, fitted, ("F_s0", "c_s"))
    assert "Stribeck pair drifted" in w and "sigma and F_c0 agree" not in w
