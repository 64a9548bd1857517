"""The mill's entrance cycle (issue 18): sequencer order and force balance by hand, ten bumpless cycles,
the parameter file and the per-cycle table."""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.closed_loop import (
    MILL_CYCLE_COLUMNS,
    MILL_LOG_NAMES,
    CylinderMode,
    MillCycle,
    MillLoops,
    MillSequencer,
    Phase,
    mill_study,
    run_mill_cycle,
    write_mill_table,
)
from pgnn_casadi.errors import ConfigurationError, ParameterError, UnitError
from pgnn_casadi.plant import MillEntrance, load_mill

F_DES = 5000.0


def _drive_sequencer(steps: int = 2200) -> list[dict[str, float]]:
    """The controller Function alone, fed by a scripted plant: every force follows its set-point one
    period late (perfect tracking), the leader moves at 40 mm/s, the other at its velocity demand's
    target once in velocity mode; while the other moves freely its force is 450 N (its friction)."""
    mill = load_mill("mill")
    seq = MillSequencer(A_bar=mill.cylinder.A_bar, loops=MillLoops(encoder_step=0.0))
    fn = seq.function()
    cyc, Ts, v = seq.cycle, seq.loops.Ts, 0.04
    x = [cyc.x_start + 0.04, cyc.x_start]
    c = seq.initial_state(F_des=F_DES, x1=x[0], x2=x[1])
    F = [F_DES, 0.0]
    rows = []
    for _ in range(steps):
        u, c, log = fn([F[0], x[0], F[1], x[1]], [F_DES, F_DES], c)
        d = dict(zip(MILL_LOG_NAMES, np.array(log).ravel(), strict=True))
        g = np.array(u).ravel()[2:]
        d["g1"], d["g2"] = float(g[0]), float(g[1])
        rows.append(d)
        for j in range(2):
            mode = CylinderMode(int(round(d[f"mode{j + 1}"])))
            if mode is CylinderMode.FORCE:
                F[j] = d[f"F_ref{j + 1}"]
                x[j] += v * Ts if g[j] > 0.5 or d["phase"] == Phase.RELEASE.value else 0.0
            elif mode is CylinderMode.VELOCITY:
                F[j] = 450.0
                x[j] += v * Ts
            else:
                F[j] = 0.0  # position mode: holding x_start in this script
    return rows


def test_sequencer_mode_order_and_overlap_force_balance_by_hand():
    rows = _drive_sequencer()
    cyc = MillCycle()
    Ts = MillLoops().Ts
    phases = [int(r["phase"]) for r in rows]
    order = [phases[0]] + [p for a, p in itertools.pairwise(phases) if p != a]
    P = Phase
    assert order[:6] == [P.PUSH.value, P.APPROACH.value, P.GRIP.value, P.OVERLAP.value, P.RELEASE.value, P.PUSH.value]
    swap = next(i for i, r in enumerate(rows) if r["cycle"] == 1)
    assert rows[swap]["lead"] == 1 and rows[swap - 1]["lead"] == 0  # the roles swapped, one cycle counted

    def modes(j: int) -> list[int]:
        ms = [int(r[f"mode{j}"]) for r in rows[: swap + 1]]
        return [ms[0]] + [m for a, m in itertools.pairwise(ms) if m != a]

    F_, V_, X_ = (m.value for m in (CylinderMode.FORCE, CylinderMode.VELOCITY, CylinderMode.POSITION))
    assert modes(2) == [X_, V_, F_]  # the incoming cylinder: hold, match speed, push
    assert modes(1) == [F_, X_]  # the leader pushes until it returns after the swap
    grip = [i for i, p in enumerate(phases) if p == P.GRIP.value]
    assert len(grip) == round(cyc.t_grip / Ts)
    for i in grip:  # the other's 450 N is taken off the leader's set-point as soon as it grips
        assert rows[i]["g2"] == 1.0 and rows[i]["F_ref1"] == pytest.approx(F_DES - 450.0)
    overlap = [i for i, p in enumerate(phases) if p == P.OVERLAP.value]
    assert len(overlap) == round(cyc.t_overlap / Ts)
    for k, i in enumerate(overlap):  # hand computation of the ramp and of the constant resultant
        F2 = 450.0 + (F_DES - 450.0) * min(k * Ts / cyc.t_overlap, 1.0)
        assert rows[i]["F_ref2"] == pytest.approx(F2, abs=1e-6)
        assert rows[i]["F_ref1"] + rows[i]["F_ref2"] == pytest.approx(F_DES, abs=1e-6)
        assert rows[i]["g1"] == rows[i]["g2"] == 1.0
    release = [i for i, p in enumerate(phases) if p == P.RELEASE.value]
    for i in release:
        assert rows[i]["g1"] == 0.0 and rows[i]["F_ref1"] == 0.0 and rows[i]["F_ref2"] == F_DES


def test_sequencer_initial_state_and_helpers():
    seq = MillSequencer(A_bar=1e-3)
    assert len(seq.initial_state(F_des=F_DES, x1=0.0, x2=-0.1)) == len(seq.state_names)
    assert seq.grippers(Phase.RELEASE) == (False, True)
    assert seq.cylinder_modes(Phase.PUSH) == (CylinderMode.FORCE, CylinderMode.POSITION)
    with pytest.raises(ConfigurationError, match="x_start"):
        MillCycle(x_start=0.1, x_handover=0.0)
    with pytest.raises(ConfigurationError, match="ki must be positive"):
        MillLoops(velocity=MillLoops().velocity.__class__(kp=1.0, ki=0.0, Ts=0.004))
    with pytest.raises(ConfigurationError, match=r"half stroke"):
        MillCycle(x_handover=0.16).check_stroke(0.34, 0.04)


@pytest.fixture(scope="module")
def two_cycles():
    return run_mill_cycle(load_mill("mill"), cycles=2, noise_seed=5)


@pytest.mark.slow
def test_ten_cycles_with_pi_alone_are_bumpless_and_within_the_band():
    """Acceptance check 1 of issue 18 (about 15 s)."""
    run = run_mill_cycle(load_mill("mill"), cycles=10, noise_seed=5)
    assert len(run.cycles) == 10
    assert [c.lead for c in run.cycles] == [1, 2] * 5
    for c in run.cycles:
        # at every mode switch the valve command moves by no more than the rate limit, and the loop
        # asked for no more either (the preload, not the limiter, makes the transfer bumpless)
        assert c.switch_jump_pct <= run.rate_limit + 1e-9
        assert c.switch_jump_unlimited_pct <= run.rate_limit + 1e-9
        assert c.max_error_handover_N <= 500.0  # the documented band: 10 % of the 5 kN push
        assert c.max_error_push_N < 200.0
        assert 30.0 < c.v_push_mm_s < 50.0
    assert run.band_ok
    assert all(math.isfinite(v) for v in run.mean().values())


def test_two_cycles_bumpless(two_cycles):
    for c in two_cycles.cycles:
        assert c.switch_jump_unlimited_pct <= two_cycles.rate_limit + 1e-9
        assert c.max_error_handover_N <= 500.0


def test_per_cycle_table_format(two_cycles, tmp_path: Path):
    from pgnn_casadi.closed_loop import MillStudy

    study = MillStudy(runs={"PI": (two_cycles,)}, seeds=(5,), n_cycles=2, settings={})
    table, summary = write_mill_table(study, tmp_path)
    with table.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == MILL_CYCLE_COLUMNS
    assert len(rows) == 3 and rows[1][:3] == ["PI", "5", "1"]
    s = study.summary()
    assert set(s) >= {"cycles", "ise", "max_force_error_N", "handover_ripple_N", "speed_dip_mm_s"}
    assert s["cycles"] == 2 and set(s["ise"]["PI"]) >= {"push", "handover"}
    assert "| PI |" in study.markdown()
    assert summary.is_file()


def test_too_short_a_run_says_what_the_sequencer_waited_for():
    mill = load_mill("mill")
    slow = MillCycle(x_start=-0.1300025, x_tol=1e-7)  # off the encoder's 5 um grid: never "at the start"
    with pytest.raises(ConfigurationError, match=r"handovers.*PUSH"):
        mill_study(mill, {"PI": None}, seeds=(5,), cycles=1, cycle=slow)


def test_mill_parameter_file(tmp_path: Path):
    good = tmp_path / "m.toml"
    good.write_text('base = "paper"\nF_yield = "2500 N"\n[mill]\nm_billet = "40 kg"\n', encoding="utf-8")
    mp = load_mill(good)
    assert (mp.m_billet, mp.tau_grip, mp.cylinder.F_yield) == (40.0, 0.005, 2500.0)
    assert MillEntrance(mp).state_names[:11] == ("x", "v", "pA", "pB", "x2", "v2", "pA2", "pB2", "xb", "vb", "F_lag")
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "paper"\n[mill]\nmass = "40 kg"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=r"unknown name.*m_billet"):
        load_mill(bad)
    bad.write_text('base = "paper"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=r"no \[mill\] section"):
        load_mill(bad)
    bad.write_text('base = "paper"\n[mill]\nm_billet = "40 m"\n', encoding="utf-8")
    with pytest.raises(UnitError):
        load_mill(bad)


def test_cli_refuses_options_of_the_other_experiments(tmp_path: Path):
    from pgnn_casadi.cli import main

    out = tmp_path / "out"
    assert main(["closed-loop", "mill-cycle", "--seed", "3", "--out", str(out)]) == 2
    assert main(["closed-loop", "mill-cycle", "--ff", "pgnn", "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.slow
def test_cli_mill_cycle_writes_the_table_and_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    from pgnn_casadi.cli import main

    out = tmp_path / "out"
    assert main(["closed-loop", "mill-cycle", "--cycles", "2", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {
        "mill_cycles.csv",
        "mill_cycle.json",
        "fig07_mill_cycle.png",
        "fig07_mill_handover.png",
    }
    assert "| PI |" in capsys.readouterr().out
    assert main(["closed-loop", "mill-cycle", "--cycles", "2", "--out", str(out)]) == 2  # exists: --force needed


def test_the_ideal_rig_runs_too():
    """White position noise (ideal preset): the sequencer compares low-passed speeds, so it still matches."""
    from pgnn_casadi.sim import VirtualRig

    mill = load_mill("mill")
    run = run_mill_cycle(mill, cycles=1, rig=VirtualRig.ideal(mill.cylinder))
    assert run.band_ok and run.cycles[0].switch_jump_unlimited_pct <= run.rate_limit


def test_a_misspelt_experiment_lists_the_mill_cycle_too(capsys: pytest.CaptureFixture) -> None:
    from pgnn_casadi.cli import main

    assert main(["closed-loop", "mill-cyc", "--out", "never"]) != 0
    err = capsys.readouterr().err
    assert "unknown experiment 'mill-cyc'" in err and "mill-cycle" in err and "Traceback" not in err
