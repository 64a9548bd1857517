"""Tests of pgnn_casadi.identify: acceptance checks 1-5 of issue 3 on small problems.

Independent references: finite differences of the cost (for the exact Jacobian), a Monte-Carlo
spread of refits (for the covariance), the true parameter values of the simulated data, and the
documented job/JSON layouts.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.errors import ConfigurationError, IdentificationError, InputFileError, OutputExistsError, UnitError
from pgnn_casadi.identify import (
    FitOptions,
    IdentificationJob,
    LogKind,
    Problem,
    Shooting,
    identify,
    load_job,
    make_experiment,
    nrmse_fit,
    write_outputs,
)
from pgnn_casadi.identify._problem import _NonFinite
from pgnn_casadi.plant import (
    MODEL_PARAMETERS,
    FreeCylinder,
    PrescribedMotion,
    Process,
    SpoolDynamics,
    load_parameters,
    paper_parameters,
    parameter_vector,
)
from pgnn_casadi.sim import SimulationSettings, Simulator, Trajectory

# table_check=False where the valve table check is not what a test is about: it refits with a second
# model and doubles a fit's time (tests/test_valve_interpolation.py and the CLI contract test keep it)

PS = paper_parameters()
TRUTH = dict(zip(MODEL_PARAMETERS, parameter_vector(PS), strict=True))
NOISE = {"v_mm_s": 2e-4, "pA_bar": 5e3, "pB_bar": 5e3}  # SI standard deviations
SCALE = {"v_mm_s": 1e3, "pA_bar": 1e-5, "pB_bar": 1e-5}
FREE5 = ("sigma", "F_c0", "F_s0", "c_s", "C_i")
INIT5 = {"sigma": 1200.0, "F_c0": 250.0, "F_s0": 150.0, "c_s": 3e-3, "C_i": 3e-12}
BOUNDS5 = {
    "sigma": (0.0, math.inf),
    "F_c0": (0.0, math.inf),
    "F_s0": (0.0, math.inf),
    "c_s": (1e-4, 0.05),
    "C_i": (0.0, math.inf),
}


# ---------------------------------------------------------------------- data helpers
def _add_noise(tr, rng, channels):
    return tr.with_columns(**{c: tr[c] + rng.normal(0.0, NOISE[c] * SCALE[c], tr[c].size) for c in channels})


def step_experiments(*, fs, max_step, n, amps=(10.0, -10.0, 20.0), spool=None, rng=None):
    cfg = FreeCylinder(PS, spool=spool)
    sim = Simulator(cfg, SimulationSettings(fs=fs, max_step=max_step, error_control=None))
    out = []
    for a in amps:
        u = np.r_[np.zeros(10), np.full(n, a)]
        tr = sim.run({"u": u}, x0=cfg.state(x=-0.15 if a > 0 else 0.15))
        if rng is not None:
            tr = _add_noise(tr, rng, ("v_mm_s", "pA_bar", "pB_bar"))
        out.append(
            make_experiment(
                tr,
                name=f"step{a:+.0f}",
                fit=("v_mm_s", "pA_bar", "pB_bar"),
                noise=NOISE,
                initial_state={"v": 0.0},
                estimate_x0=("pA", "pB"),
            )
        )
    return out


def blocked_experiment(*, fs, max_step, seg, spool=None, rng=None):
    cfg = PrescribedMotion(PS, spool=spool)
    sim = Simulator(cfg, SimulationSettings(fs=fs, max_step=max_step, error_control=None))
    u = np.r_[np.zeros(10), np.full(seg, 2.0), np.zeros(seg), np.full(seg, -2.0), np.zeros(seg)]
    n = u.size
    tr = sim.run({"u": u, "x": np.zeros(n), "v": np.zeros(n)}, x0=cfg.state(pA=5e5, pB=5e5))
    if rng is not None:
        tr = _add_noise(tr, rng, ("pA_bar", "pB_bar"))
    return make_experiment(
        tr,
        name="blocked",
        kind=LogKind.PRESCRIBED_MOTION,
        fit=("pA_bar", "pB_bar"),
        noise=NOISE,
        inputs={"x": 0.0, "v": 0.0},
        estimate_x0=("pA", "pB"),
    )


def _rel(name, value):
    return value / TRUTH[name] - 1.0


# ---------------------------------------------------------------------- check 1
@pytest.mark.slow
def test_noiseless_recovery_or_flagged():
    """Check 1: noiseless data from the model itself; each parameter to 1 % or flagged."""
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=200) + [blocked_experiment(fs=500.0, max_step=2.5e-4, seg=100)]
    job = IdentificationJob.build(
        PS,
        FREE5,
        exps,
        initial=INIT5,
        bounds=BOUNDS5,
        options=FitOptions(jit=False, max_step=2.5e-4, table_check=False),
    )
    res = identify(job)
    assert res.converged
    flagged = [
        n for n in FREE5 if any(w.startswith(f"{n} is poorly") or w.startswith(f"{n} is not") for w in res.warnings)
    ]
    for n in FREE5:
        if n in flagged:
            lo, hi = res.ci95[n]
            assert hi - lo > abs(res.estimates[n]), n  # the CI says so
        else:
            assert abs(_rel(n, res.estimates[n])) < 0.01, (n, res.estimates[n])
    # the protocol cannot pin down the Stribeck parameters: the warning names them
    assert set(flagged) <= {"F_s0", "c_s"}
    stribeck = [w for w in res.warnings if "F_s0" in w or "c_s" in w]
    assert stribeck and any("slow-speed ramps" in w for w in stribeck)
    # noiseless: the residual is at rounding level, yet the CI reflects the stated noise
    assert res.variance_factor < 1e-12
    assert 1e-4 < res.std_error["sigma"] / TRUTH["sigma"] < 0.05


# ---------------------------------------------------------------------- check 2
@pytest.mark.slow
def test_noisy_virtual_rig_recovery_and_coverage():
    """Check 2 (small): noisy data from a rig with second-order spool lag, the spool known in the
    fitted model; sigma, F_c0 within 5 %, truths inside the 95 % CIs, C_i within 10 %."""
    rng = np.random.default_rng(4)
    spool = SpoolDynamics.second_order(60.0, 0.8)
    truth_settings = dict(fs=1000.0, max_step=1.25e-4 / 4)  # the rig integrates 4x finer
    exps = step_experiments(n=400, spool=spool, rng=rng, **truth_settings) + [
        blocked_experiment(seg=150, spool=spool, rng=rng, **truth_settings)
    ]
    job = IdentificationJob.build(
        PS,
        FREE5,
        exps,
        initial=INIT5,
        bounds=BOUNDS5,
        spool=spool,
        options=FitOptions(jit=False, max_step=1.25e-4, table_check=False),
    )
    res = identify(job)
    assert res.converged
    assert abs(_rel("sigma", res.estimates["sigma"])) < 0.05
    assert abs(_rel("F_c0", res.estimates["F_c0"])) < 0.05
    assert abs(_rel("C_i", res.estimates["C_i"])) < 0.10
    for n in FREE5:
        lo, hi = res.ci95[n]
        assert lo <= TRUTH[n] <= hi, (n, res.estimates[n], (lo, hi))
    assert 0.8 < res.variance_factor < 1.25
    assert all(v > 90.0 for fp in res.fit_percent.values() for v in fp.values())


# ---------------------------------------------------------------------- check 5
@pytest.mark.slow
def test_standard_error_matches_monte_carlo():
    """Check 5: reported std. error within 30 % of the spread over 60 noisy refits."""
    cfg = FreeCylinder(PS)
    sim = Simulator(cfg, SimulationSettings(fs=500.0, max_step=2.5e-4, error_control=None))
    u = np.r_[np.zeros(5), np.full(145, 14.0)]
    x0 = cfg.state(x=-0.15)
    clean = sim.run({"u": u}, x0=x0)
    x0_map = dict(zip(cfg.state_names, x0, strict=True))
    rng = np.random.default_rng(12345)
    est = {"sigma": [], "F_c0": []}
    reported = {"sigma": [], "F_c0": []}
    for _ in range(60):
        tr = _add_noise(clean, rng, ("v_mm_s", "pA_bar", "pB_bar"))
        exp = make_experiment(tr, name="mc", fit=("v_mm_s", "pA_bar", "pB_bar"), noise=NOISE, initial_state=x0_map)
        # white noise only (the log is the model's own: no sub-sample timing error in its transients)
        opts = FitOptions(jit=False, max_step=2.5e-4, table_check=False, timing_noise=False)
        job = IdentificationJob.build(PS, ("sigma", "F_c0"), [exp], options=opts)
        res = identify(job)
        assert res.converged
        for n in est:
            est[n].append(res.estimates[n])
            reported[n].append(res.std_error[n])
    for n in est:
        spread = float(np.std(est[n], ddof=1))
        se = float(np.mean(reported[n]))
        assert abs(se / spread - 1.0) < 0.30, (n, se, spread)


# ---------------------------------------------------------------------- exactness
def test_jacobian_matches_finite_differences():
    """The AD gradient and Gauss-Newton matrix agree with central differences of the cost."""
    rng = np.random.default_rng(1)
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=60, amps=(14.0,), rng=rng)
    job = IdentificationJob.build(
        PS,
        ("sigma", "F_c0", "C_i"),
        exps,
        initial={"sigma": 1800.0, "F_c0": 380.0, "C_i": 1.5e-12},
        options=FitOptions(jit=False, max_step=2.5e-4, table_check=False),
    )
    pb = Problem(job, jit=False, max_step=2.5e-4)
    z = pb.z0()
    lin = pb.evaluate(z, jacobian=True)
    h = 1e-6
    for i in range(pb.nz):
        e = np.zeros(pb.nz)
        e[i] = h
        fd = (pb.evaluate(z + e, jacobian=False).cost - pb.evaluate(z - e, jacobian=False).cost) / (2 * h)
        assert fd == pytest.approx(lin.g[i], rel=1e-5, abs=1e-6 * np.abs(lin.g).max())


def _multiple_shooting(exps):
    """The step experiments in multiple shooting (0.1 s intervals), starting at rest with the
    initial pressures estimated."""
    return tuple(
        make_experiment(
            e.log,
            name=e.name,
            fit=e.fit,
            noise=e.noise,
            initial_state={"v": 0.0},
            estimate_x0=("pA", "pB"),
            shooting=Shooting.MULTIPLE,
            interval=0.1,
        )
        for e in exps
    )


def test_multiple_shooting_agrees_with_single_shooting():
    rng = np.random.default_rng(2)
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=150, amps=(14.0, -14.0), rng=rng)
    opts = FitOptions(jit=False, max_step=2.5e-4, table_check=False)
    single = identify(
        IdentificationJob.build(PS, ("sigma", "F_c0"), exps, initial={"sigma": 1500.0, "F_c0": 300.0}, options=opts)
    )
    ms = _multiple_shooting(exps)
    multi = identify(
        IdentificationJob.build(PS, ("sigma", "F_c0"), ms, initial={"sigma": 1500.0, "F_c0": 300.0}, options=opts)
    )
    assert multi.converged and single.converged
    assert multi.experiments[0].intervals == 3
    for n in ("sigma", "F_c0"):
        assert multi.estimates[n] == pytest.approx(single.estimates[n], rel=1e-6)
        assert multi.std_error_gn[n] == pytest.approx(single.std_error_gn[n], rel=1e-3)
    assert multi.cost == pytest.approx(single.cost, rel=1e-8)


def test_threads_give_the_same_numbers_bit_for_bit():
    """Independent windows simulated on two threads give the serial run's cost, Gauss-Newton model,
    scores, continuity constraints and simulation bit for bit (single and multiple shooting)."""
    rng = np.random.default_rng(12)
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=150, amps=(14.0, -14.0, 20.0), rng=rng)
    ms = _multiple_shooting(exps)
    for experiments in (exps, ms):
        job = IdentificationJob.build(
            PS, ("sigma", "F_c0", "C_i"), experiments, initial={"sigma": 1500.0, "F_c0": 300.0, "C_i": 1e-12}
        )
        one, two = (Problem(job, jit=False, max_step=2.5e-4, threads=t) for t in (1, 2))
        assert len(one.chains) == 3 and two.workers(3) == 2
        z = one.z0() * 1.02
        for jac in (False, True):
            a, b = one.evaluate(z, jacobian=jac), two.evaluate(z, jacobian=jac)
            assert a.cost == b.cost and np.array_equal(a.c, b.c)
            assert all(np.array_equal(x, y) for x, y in zip(a.channel_ss, b.channel_ss, strict=True))
            if jac:
                assert np.array_equal(a.H, b.H) and np.array_equal(a.g, b.g)
                assert all(
                    np.array_equal(i, k) and np.array_equal(s, t)
                    for (i, s), (k, t) in zip(a.scores, b.scores, strict=True)
                )
                assert (a.C is None) == (b.C is None)
                if a.C is not None:
                    assert (a.C != b.C).nnz == 0
        assert all(np.array_equal(x, y) for x, y in zip(one.simulate(z), two.simulate(z), strict=True))
        # several points at once: each point's cost as evaluate gives it, None where it fails
        bad = z.copy()
        bad[one.n_theta :] = 1e300  # initial states beyond any range: the simulation overflows
        for pb in (one, two):
            many = pb.evaluate_many([z, 1.01 * z, bad])
            assert [m.cost for m in many[:2]] == [pb.evaluate(w, jacobian=False).cost for w in (z, 1.01 * z)]
            assert many[2] is None
            nan = z.copy()
            nan[0] = np.nan  # passes the friction's min/max: would give a finite cost
            assert pb.evaluate_many([nan]) == [None]
            with pytest.raises(_NonFinite):
                pb.evaluate(nan, jacobian=False)
    with pytest.raises(ConfigurationError, match="threads must be a positive integer"):
        FitOptions(threads=0)


def test_chains_own_unknowns_separate_once_the_parameters_are_held():
    """The solver's block steps rely on it: each chain's share of the cost depends on the parameters
    and its own unknowns only (moving another chain's initial states leaves it bit for bit), the
    shares sum to the cost, and the Gauss-Newton matrix has no entries between two chains' own
    unknowns. Every unknown but the parameters belongs to exactly one chain."""
    rng = np.random.default_rng(12)
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=150, amps=(14.0, -14.0, 20.0), rng=rng)
    for experiments in (exps, _multiple_shooting(exps)):
        job = IdentificationJob.build(
            PS, ("sigma", "F_c0", "C_i"), experiments, initial={"sigma": 1500.0, "F_c0": 300.0, "C_i": 1e-12}
        )
        pb = Problem(job, jit=False, max_step=2.5e-4)
        blocks = pb.chain_unknowns
        owned = np.sort(np.concatenate(blocks))
        assert np.array_equal(owned, np.arange(pb.n_theta, pb.nz))
        z = pb.z0() * 1.02
        base = pb.evaluate(z, jacobian=True)
        shares = pb.chain_costs(base)
        assert shares.shape == (len(pb.chains),)
        assert shares.sum() == pytest.approx(base.cost, rel=1e-12)
        for a, ba in enumerate(blocks):
            for b, bb in enumerate(blocks):
                if a != b:
                    assert not np.any(base.H[np.ix_(ba, bb)])
        moved = z.copy()
        moved[blocks[0]] *= 1.01
        plain = pb.chain_costs(pb.evaluate(z, jacobian=False))  # (the sums run in another order)
        after = pb.chain_costs(pb.evaluate(moved, jacobian=False))
        assert after[0] != plain[0]
        assert np.array_equal(after[1:], plain[1:])


def test_process_fit_of_yield_and_lag():
    """F_yield and tau_ext (Eqs. 11-13) from a noiseless pushing-force log."""
    cfg = Process(PS)
    sim = Simulator(cfg, SimulationSettings(fs=1000.0, max_step=1.25e-4))
    u = np.r_[np.zeros(10), np.linspace(0.0, 30.0, 150), np.full(140, 30.0)]
    tr = sim.run({"u": u}, x0=cfg.default_state())
    assert tr["v_mm_s"].max() > 5.0  # it does push through yield
    exp = make_experiment(
        tr,
        name="push",
        kind=LogKind.PROCESS,
        fit=("v_mm_s", "pA_bar", "F_ext_N"),
        noise={"v_mm_s": 2e-4, "pA_bar": 5e3, "F_ext_N": 5.0},
    )
    job = IdentificationJob.build(
        PS,
        ("F_yield", "tau_ext"),
        [exp],
        initial={"F_yield": 3500.0, "tau_ext": 0.004},
        options=FitOptions(jit=False, max_step=1.25e-4, table_check=False),
    )
    res = identify(job)
    assert res.converged
    for n in ("F_yield", "tau_ext"):
        assert abs(_rel(n, res.estimates[n])) < 0.01


def test_nrmse_matches_definition():
    y = np.array([1.0, 4.0, 2.0, 8.0])
    ys = np.array([1.5, 3.0, 2.5, 7.0])
    ref = 100 * (1 - np.sqrt(np.sum((y - ys) ** 2)) / np.sqrt(np.sum((y - y.mean()) ** 2)))
    assert nrmse_fit(y, ys) == pytest.approx(ref, rel=1e-14)


# ---------------------------------------------------------------------- job files and CLI
def _write_job(tmp: Path, body: str, *, with_log: bool = True) -> Path:
    if with_log:
        cfg = FreeCylinder(PS)
        sim = Simulator(cfg, SimulationSettings(fs=500.0, max_step=2.5e-4, error_control=None))
        u = np.r_[np.zeros(5), np.full(75, 14.0)]
        tr = _add_noise(
            sim.run({"u": u}, x0=cfg.state(x=-0.15)), np.random.default_rng(5), ("v_mm_s", "pA_bar", "pB_bar")
        )
        keep = ("u_pct", "x_mm", "v_mm_s", "pA_bar", "pB_bar")  # what a rig logs
        Trajectory(tr.t, {c: tr[c] for c in keep}).write(tmp / "step_14.csv", force=True)
    job = tmp / "job.toml"
    job.write_text(body, encoding="utf-8")
    return job


GOOD_JOB = """params = "paper"
free = ["sigma", "F_c0"]
[initial]
sigma = "1500 N*s/m"
[bounds]
F_c0 = ["0 N", "2000 N"]
[noise]
v_mm_s = "0.2 mm/s"
pA_bar = "0.05 bar"
pB_bar = "0.05 bar"
[solver]
jit = false
[simulation]
max_step = "0.25 ms"
[[experiment]]
file = "step_14.csv"
kind = "free"
fit = ["v_mm_s", "pA_bar", "pB_bar"]
initial_state = { v = "0 m/s" }
"""


def test_cli_writes_contract_outputs(tmp_path, capsys):
    job = _write_job(tmp_path, GOOD_JOB)
    out = tmp_path / "fit"
    assert main(["identify", str(job), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "iter" in cap.err and "cost" in cap.err  # progress while it runs
    doc = json.loads((out / "params.json").read_text())
    extensions = {
        "intervals_known",
        "start",
        "prefit",
        "variance_factor",
        "ci95_noise",
        "valve_table_shift",
    }  # issue 13, later
    assert extensions <= set(doc)
    assert set(doc) - extensions == {
        "estimates",
        "units",
        "std_error",
        "ci95",
        "correlation",
        "fit_percent",
        "cost",
        "converged",
        "iterations",
        "seconds",
        "warnings",
    }
    assert doc["units"] == {"sigma": "N*s/m", "F_c0": "N"}
    assert doc["correlation"]["names"] == ["sigma", "F_c0"]
    assert np.asarray(doc["correlation"]["matrix"]).shape == (2, 2)
    assert set(doc["fit_percent"]) == {"step_14"}
    assert set(doc["fit_percent"]["step_14"]) == {"v_mm_s", "pA_bar", "pB_bar"}
    assert doc["converged"] is True
    lo, hi = doc["ci95"]["sigma"]
    assert lo < doc["estimates"]["sigma"] < hi
    assert abs(doc["estimates"]["sigma"] / 2000.0 - 1) < 0.05
    # params.toml: the complete updated set, loadable and carrying the estimates
    ps = load_parameters(out / "params.toml")
    assert ps.sigma == doc["estimates"]["sigma"] and ps.F_c0 == doc["estimates"]["F_c0"]
    assert ps.m == PS.m and ps.C_i == PS.C_i
    report = (out / "report.md").read_text()
    assert report.startswith("# Identification report")
    # what they cover (the noise and the valve table's interpolation) and what they do not
    assert "widened on each side by the table shift" in report and "Where the model is not the rig" in report
    assert set(doc["valve_table_shift"]) == {"sigma", "F_c0"}
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "fit_velocity.png" in pngs and "fit_step_14.png" in pngs and "correlation.png" in pngs
    assert all((out / p).stat().st_size < 400_000 for p in pngs)
    # refuses to overwrite, --force replaces
    before = (out / "params.json").read_text()
    assert main(["identify", str(job), "--out", str(out), "--quiet", "--no-plots"]) == 2
    assert "exists" in capsys.readouterr().err
    assert (out / "params.json").read_text() == before
    assert main(["identify", str(job), "--out", str(out), "--force", "--quiet", "--no-plots"]) == 0
    assert not list(out.glob("*.png"))


BAD_JOBS = {
    "missing file": (GOOD_JOB.replace('file = "step_14.csv"', 'file = "nope.csv"'), "not found"),
    "missing channel": (GOOD_JOB.replace('"pB_bar"]', '"F_N"]'), "F_N is missing from the log"),
    "unknown parameter": (GOOD_JOB.replace('"F_c0"]', '"F_coulomb"]'), "unknown parameter 'F_coulomb'"),
    "inverted bounds": (GOOD_JOB.replace('["0 N", "2000 N"]', '["2000 N", "0 N"]'), "inverted"),
    "wrong unit": (GOOD_JOB.replace('"1500 N*s/m"', '"1500 N"'), "expected a damping"),
    "unit missing": (GOOD_JOB.replace('"1500 N*s/m"', "1500"), "a unit is missing"),
    "unknown key": (GOOD_JOB.replace('kind = "free"', 'kind = "free"\nfitt = ["v_mm_s"]'), "unknown key(s) fitt"),
    "unknown kind": (GOOD_JOB.replace('kind = "free"', 'kind = "blocked"'), "unknown kind 'blocked'"),
    "initial out of bounds": (GOOD_JOB.replace('["0 N", "2000 N"]', '["500 N", "2000 N"]'), "outside its bounds"),
    "spool without zeta": (
        GOOD_JOB.replace("[solver]", '[spool]\nf_n = "60 Hz"\n[solver]'),
        "f_n needs its damping ratio, e.g. zeta = 0.7",
    ),
    "bad bound pair": (
        GOOD_JOB.replace('["0 N", "2000 N"]', '["0 N"]'),
        'e.g. ["0 N", "2000 N"] ("inf" for no upper bound)',
    ),
    "nan bound": (GOOD_JOB.replace('["0 N", "2000 N"]', '["nan N", "2000 N"]'), "not finite"),
    "zero threads": (
        GOOD_JOB.replace("jit = false", "jit = false\nthreads = 0"),
        "solver.threads: expected a positive integer (leave it out to use every CPU)",
    ),
    "table check not a bool": (
        GOOD_JOB.replace("jit = false", 'jit = false\ntable_check = "yes"'),
        "solver.table_check: expected true or false",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_JOBS))
def test_bad_jobs_give_clear_errors_and_write_nothing(tmp_path, capsys, case):
    body, expected = BAD_JOBS[case]
    job = _write_job(tmp_path, body)
    out = tmp_path / "fit"
    assert main(["identify", str(job), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert "pgnn-fit: error:" in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml", "step_14.csv"]


def test_threads_option_of_the_cli(tmp_path, capsys):
    job = _write_job(tmp_path, GOOD_JOB)
    assert main(["identify", str(job), "--out", str(tmp_path / "bad"), "--quiet", "--threads", "0"]) == 2
    assert "--threads must be a positive integer, got 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    assert main(["identify", str(job), "--out", str(tmp_path / "one"), "--quiet", "--threads", "1"]) == 0
    assert main(["identify", str(job), "--out", str(tmp_path / "two"), "--quiet", "--threads", "2"]) == 0
    one, two = (json.loads((tmp_path / d / "params.json").read_text()) for d in ("one", "two"))
    assert one["estimates"] == two["estimates"] and one["cost"] == two["cost"]


def test_bad_job_exception_types(tmp_path):
    with pytest.raises(InputFileError):
        load_job(tmp_path / "absent.toml")
    with pytest.raises(UnitError):
        load_job(_write_job(tmp_path, BAD_JOBS["wrong unit"][0]))
    with pytest.raises(IdentificationError, match="inverted"):
        load_job(_write_job(tmp_path, BAD_JOBS["inverted bounds"][0]))


def test_not_converged_is_written_and_reported(tmp_path, capsys):
    job = _write_job(tmp_path, GOOD_JOB)
    out = tmp_path / "fit"
    assert main(["identify", str(job), "--out", str(out), "--max-iter", "1", "--no-plots"]) == 1
    captured = capsys.readouterr()
    assert "did NOT converge" in captured.err
    # the summary on stdout says "unknown" (as report.md), never inf or [nan, nan]
    table = captured.out.split("cost ")[0]
    assert "unknown" in table and "nan" not in table and "inf" not in table, table
    doc = json.loads((out / "params.json").read_text())
    assert doc["converged"] is False and doc["iterations"] == 1
    assert doc["variance_factor"] > 0  # a script can check the misfit against the stated noise
    # identifiability from the last iterate's Jacobian is a hint, said as such
    corr = [w for w in doc["warnings"] if "strongly correlated" in w]
    assert corr and all(w.startswith("at the last iterate (not converged") for w in corr)
    assert any(w.startswith("not converged") for w in doc["warnings"])


def test_job_contract_paths_units_and_valve(tmp_path):
    sub = tmp_path / "jobs"
    sub.mkdir()
    _write_job(sub, GOOD_JOB)
    (sub / "valve.csv").write_text(PS.valve.to_csv_text(), encoding="utf-8")
    body = GOOD_JOB.replace('params = "paper"', 'params = "paper"\nvalve = "valve.csv"')
    body = body.replace('[initial]\nsigma = "1500 N*s/m"', '[initial]\nsigma = "1.5 kN*s/m"')
    job = load_job(_write_job(sub, body, with_log=False))
    assert job.free == ("sigma", "F_c0")
    assert job.initial == {"sigma": 1500.0, "F_c0": 400.0}
    assert job.bounds["F_c0"] == (0.0, 2000.0) and job.bounds["sigma"] == (0.0, math.inf)
    assert job.params.valve.source.endswith("valve.csv")
    assert job.params.operating_point.C_qp is None  # a new valve invalidates Table 3's values
    e = job.experiments[0]
    assert e.name == "step_14" and e.kind is LogKind.FREE and e.fs == 500.0
    assert e.noise == {"v_mm_s": 2e-4, "pA_bar": 5e3, "pB_bar": 5e3}
    assert e.initial_state == {"v": 0.0} and e.estimate_x0 == ()
    assert job.options.max_step == 2.5e-4 and job.options.jit is False


def test_write_outputs_is_atomic_and_refuses(tmp_path):
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=50, amps=(14.0,))
    res = identify(
        IdentificationJob.build(PS, ("sigma",), exps, options=FitOptions(jit=False, max_step=2.5e-4, table_check=False))
    )
    out = write_outputs(res, tmp_path / "a")
    assert (out / "params.toml").is_file()
    with pytest.raises(OutputExistsError):
        write_outputs(res, tmp_path / "a")

    def broken(_r, _d):
        raise RuntimeError("figure failed")

    with pytest.raises(RuntimeError):
        write_outputs(res, tmp_path / "a", force=True, figures=broken)
    assert (tmp_path / "a" / "params.toml").is_file()  # the earlier result survives
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]  # no temporary left over


def test_robust_covariance_follows_correlated_residuals():
    """With AR(1) residuals (rho = 0.9) the white-noise formula is ~4x too small; the sandwich
    standard error is within 25 % of the Monte-Carlo spread of a least-squares slope."""
    from scipy.signal import lfilter

    from pgnn_casadi.identify import robust_covariance

    rng = np.random.default_rng(0)
    n, rho = 2000, 0.9
    t = np.linspace(-1.0, 1.0, n)
    J = np.column_stack([t, np.ones(n)])
    H = J.T @ J
    slopes, robust, white = [], [], []
    for _ in range(200):
        e = lfilter([math.sqrt(1 - rho**2)], [1.0, -rho], rng.normal(size=n))
        beta = np.linalg.solve(H, J.T @ e)
        r = e - J @ beta
        slopes.append(beta[0])
        robust.append(math.sqrt(robust_covariance(H, None, [(np.arange(2), J * r[:, None])], 2)[0, 0]))
        white.append(math.sqrt(np.linalg.inv(H)[0, 0] * (r @ r) / (n - 2)))
    spread = float(np.std(slopes, ddof=1))
    assert abs(np.mean(robust) / spread - 1.0) < 0.25
    assert np.mean(white) / spread < 0.4


def test_a_start_on_a_kink_is_not_reported_as_converged():
    """F_c0 started at 0 (its lower bound, where the friction model has a kink): the solver's steps
    vanish while Gauss-Newton still predicts a real decrease. That is a stop, not a minimum: the fit
    probes off the kink and either stops unconverged or ends in a (local) minimum elsewhere, whose
    misfit the warnings name; it never reports the start values as a result."""
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=200)
    job = IdentificationJob.build(
        PS,
        ("sigma", "F_c0"),
        exps,
        initial={"sigma": 1500.0, "F_c0": 0.0},
        options=FitOptions(jit=False, max_step=2.5e-4, table_check=False, prefit=False),
    )
    res = identify(job)
    assert res.estimates["F_c0"] > 0.0
    if res.converged:
        assert res.variance_factor > 100 and any("times the noise levels" in w for w in res.warnings)
    else:
        assert any(w.startswith("not converged") for w in res.warnings)
    # with the pre-fit (the default) the force balance gives a start off the kink, and it converges
    res = identify(job, options=FitOptions(jit=False, max_step=2.5e-4, table_check=False))
    assert res.converged and res.start == "pre-fit"
    assert res.estimates["sigma"] == pytest.approx(2000.0, rel=1e-6)


def test_inf_upper_bound(tmp_path):
    job = load_job(_write_job(tmp_path, GOOD_JOB.replace('["0 N", "2000 N"]', '["100 N", "inf"]')))
    assert job.bounds["F_c0"] == (100.0, math.inf)


def test_warns_about_a_fitted_state_started_from_one_sample_and_a_noise_floor(tmp_path, capsys):
    """x_mm fitted while x starts from its first logged sample (helper QA: sigma biased by ~6
    standard errors), and x_mm logged without noise (its estimated noise hits the floor)."""
    body = GOOD_JOB.replace('fit = ["v_mm_s", "pA_bar", "pB_bar"]', 'fit = ["v_mm_s", "pA_bar", "pB_bar", "x_mm"]')
    body = body.replace('pB_bar = "0.05 bar"\n', 'pB_bar = "0.05 bar"\n', 1)
    job = _write_job(tmp_path, body)
    main(["identify", str(job), "--out", str(tmp_path / "fit"), "--quiet", "--max-iter", "1", "--no-plots"])
    err = capsys.readouterr().err
    assert "x starts from the" in err and "of x_mm, which is also fitted" in err
    # the log starts at rest: its first slide is a later window, which x0 does not reach (a new user
    # followed the old advice 'add "x" to x0' and x was estimated nowhere)
    assert "start of a motion" in err and "leave x_mm out of fit" in err and 'add "x" to x0' not in err
    assert "the noise of x_mm estimated from the data is at its floor" in err  # simulated x has none
    assert re.search(r"floor \([0-9.e+-]+ mm\)", err) and re.search(r"noise \([0-9.e+-]+ mm\)", err)  # units
    body_x0 = body.replace('initial_state = { v = "0 m/s" }', 'x0 = ["x"]\ninitial_state = { v = "0 m/s" }')
    job = _write_job(tmp_path, body_x0, with_log=False)
    main(["identify", str(job), "--out", str(tmp_path / "fit2"), "--quiet", "--max-iter", "1", "--no-plots"])
    err = capsys.readouterr().err
    assert "starts from the first logged sample" not in err
    assert "x (in x0) is not estimated" in err  # and the fit says so when x0 names it anyway


def test_friction_beyond_the_cylinders_force_is_flagged(tmp_path, capsys):
    """F_s0 far beyond p_S A (what a new user got with c_s held at a datasheet value): the warnings
    say the friction is implausible and name the fix; a plausible fit has no such warning."""
    body = GOOD_JOB.replace('free = ["sigma", "F_c0"]', 'free = ["sigma", "F_c0", "F_s0"]')
    body = body.replace('sigma = "1500 N*s/m"', 'sigma = "1500 N*s/m"\nF_s0 = "50000 N"')
    job = _write_job(tmp_path, body)
    main(["identify", str(job), "--out", str(tmp_path / "fit"), "--quiet", "--max-iter", "1", "--no-plots"])
    doc = json.loads((tmp_path / "fit" / "params.json").read_text())
    # the piston never breaks away at 50 kN: the estimates stay there (p_S A of the cylinder: 6914 N)
    assert doc["estimates"]["F_s0"] + doc["estimates"]["F_c0"] > 6913.5
    assert any(w.startswith("implausible friction") and "[bounds]" in w for w in doc["warnings"])
    assert main(["identify", str(_write_job(tmp_path, GOOD_JOB, with_log=False)), "--out", str(tmp_path / "ok")]) == 0
    ok = json.loads((tmp_path / "ok" / "params.json").read_text())
    assert not any(w.startswith("implausible friction") for w in ok["warnings"])
