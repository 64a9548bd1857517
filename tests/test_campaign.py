"""Tests of pgnn_casadi.identify: the virtual-rig identification campaign."""

from __future__ import annotations

import numpy as np
import pytest

from pgnn_casadi.errors import OutputExistsError
from pgnn_casadi.identify import (
    PAPER_RIG_CAMPAIGN,
    QUICK_AMPLITUDES,
    LogKind,
    blocked_piston_log,
    load_job,
    make_identification_campaign,
    step_log,
)
from pgnn_casadi.sim import read_log


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp") / "rig"
    return make_identification_campaign(out, seed=3, quick=True, rig=PAPER_RIG_CAMPAIGN)


def test_campaign_writes_loadable_jobs(campaign):
    job = load_job(campaign)
    kinds = [e.kind for e in job.experiments]
    assert kinds.count(LogKind.FREE) == len(QUICK_AMPLITUDES)
    assert kinds[-1] is LogKind.PRESCRIBED_MOTION
    assert job.free == ("sigma", "F_c0", "F_s0", "c_s", "C_i")
    assert job.spool is not None and job.spool == PAPER_RIG_CAMPAIGN.spool  # known, declared effect
    blocked = job.experiments[-1]
    assert blocked.inputs == {"x": 0.0, "v": 0.0}
    assert blocked.estimate_x0 == ("pA", "pB")
    assert job.experiments[0].noise == {"v_mm_s": 2e-4, "pA_bar": 5e3, "pB_bar": 5e3}
    steps_only = load_job(campaign.with_name("job_steps.toml"))
    assert all(e.kind is LogKind.FREE for e in steps_only.experiments)
    assert oct(campaign.stat().st_mode & 0o777) == "0o644"


def test_campaign_logs_stay_inside_the_stroke_and_carry_noise(campaign):
    for f in sorted(campaign.parent.glob("step_*.csv")):
        log = read_log(f)
        assert np.abs(log["x_mm"]).max() < 165.0, f.name  # never reaches an end stop (170 mm)
        rest = log["u_pct"] == 0.0
        # at rest the true pressures are constant: the spread is the sensor noise (0.05 bar)
        assert np.std(log["pA_bar"][rest], ddof=1) == pytest.approx(0.05, rel=0.3)
        assert np.std(log["v_mm_s"][rest], ddof=1) == pytest.approx(0.2, rel=0.3)
        assert abs(log["v_mm_s"][-100:].mean()) > 20.0  # it moves
    b = read_log(campaign.with_name("blocked.csv"))
    assert b["pA_bar"].max() > 40.0 and b["pB_bar"].max() > 40.0  # both chambers pressurised


def test_campaign_refuses_existing_directory(campaign):
    with pytest.raises(OutputExistsError):
        make_identification_campaign(campaign.parent, quick=True)


def test_seeded_and_physical():
    rig = PAPER_RIG_CAMPAIGN
    a = step_log(rig, 14.0, rng=np.random.default_rng(9), duration=0.2)
    b = step_log(rig, 14.0, rng=np.random.default_rng(9), duration=0.2)
    assert a.equals(b)
    # blocked piston with the valve closed: pressures relax towards each other through C_i
    log = blocked_piston_log(rig, rng=np.random.default_rng(1), opening=2.0, phase=0.2)
    closed = (log.t > 0.251) & (log.t < 0.45)  # valve closed from 0.25 s to 0.45 s
    dp = log["pA_bar"][closed] - log["pB_bar"][closed]
    assert dp[0] > 20.0 and dp[-1] < 0.3 * dp[0]


@pytest.mark.slow
def test_the_committed_campaign_regenerates_byte_for_byte(tmp_path):
    """identification/paper_rig is PAPER_RIG_CAMPAIGN's campaign with seed 1 (the ideal rig's code path)."""
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "identification" / "paper_rig"
    make_identification_campaign(tmp_path / "c", seed=1, rig=PAPER_RIG_CAMPAIGN)
    for f in sorted(shipped.glob("*.csv")) + [shipped / "job.toml", shipped / "job_steps.toml"]:
        assert (tmp_path / "c" / f.name).read_bytes() == f.read_bytes(), f.name


def test_a_campaign_on_the_realistic_rig_states_its_effective_noise(tmp_path):
    from pgnn_casadi.identify import effective_noise
    from pgnn_casadi.plant import paper_parameters
    from pgnn_casadi.sim import VirtualRig

    rig = VirtualRig(paper_parameters())
    job = load_job(make_identification_campaign(tmp_path / "r", seed=2, quick=True, rig=rig))
    eff = effective_noise(rig)
    assert job.experiments[0].noise["pA_bar"] == pytest.approx(eff.pressure, rel=1e-5)
    log = read_log(tmp_path / "r" / "step_p10.csv")
    assert np.all(np.abs(np.mod(log.t, 0.001)) > 1e-5)  # the trace's own clock
    q = rig.instruments.pressure_step / 1e5
    assert np.max(np.abs(log["pA_bar"] / q - np.round(log["pA_bar"] / q))) < 1e-6  # through the ADC
    rest = log.t < 0.045
    assert np.all(log["v_mm_s"][rest] == 0.0)  # the encoder is not noisy: at rest its speed is 0
