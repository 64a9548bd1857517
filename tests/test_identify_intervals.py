"""The interval checks behind "intervals that tell the truth" (issue 13; identification guide,
"Uncertainty"): at the scale of its standard error the cost must follow the Gauss-Newton model, else
the interval is unknown; a parameter the Gauss-Newton matrix calls undetermined is "not identifiable"
only when the cost really stays flat as it moves."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from pgnn_casadi.identify._fit import _profile_flat, _quadratic_check
from pgnn_casadi.identify._solver import Point

# table_check=False where the valve table check is not what a test is about: it refits with a second
# model and doubles a fit's time (tests/test_valve_interpolation.py and the CLI contract test keep it)


def _problem(n: int):
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    return types.SimpleNamespace(
        n_constraints=0, n_theta=n, free=tuple(f"p{i}" for i in range(n)), bounds=lambda: (lo, hi)
    )


def _evaluate(cost):
    """The batch cost function the checks take: the cost at each point."""
    return lambda zs: [float(cost(np.asarray(z, dtype=float))) for z in zs]


def test_a_quadratic_cost_keeps_its_interval():
    H = np.diag([4.0, 1.0])
    cost = lambda z: 0.5 * (z - 1.0) @ H @ (z - 1.0)  # noqa: E731
    z = np.ones(2)
    se = 1.0 / np.sqrt(np.diag(H))
    out = _quadratic_check(_evaluate(cost), z, _problem(2), Point(0.0, np.zeros(0), H=H), se, np.zeros(2, bool))
    assert out == {}


def test_a_kink_within_one_standard_error_makes_the_interval_unknown():
    """Cost |z0 - 1| * 10 + 0.5 (z1 - 1)^2: the one-sided Jacobian of the kinked parameter gives a
    Gauss-Newton curvature (here 1) that says nothing about the V-shaped cost around the estimate."""
    cost = lambda z: 10.0 * abs(z[0] - 1.0) + 0.5 * (z[1] - 1.0) ** 2  # noqa: E731
    H = np.eye(2)
    out = _quadratic_check(
        _evaluate(cost), np.ones(2), _problem(2), Point(0.0, np.zeros(0), H=H), np.ones(2), np.zeros(2, bool)
    )
    assert set(out) == {"p0"} and "kink" in out["p0"] and "unknown" in out["p0"]


def test_not_identifiable_only_when_the_cost_stays_flat():
    """p0 does not enter the cost (truly undetermined); p1 has a zero Gauss-Newton curvature at the
    estimate (a kink: the cost rises |p1 - 1|^3 * 100 away from it): only p0 is confirmed."""
    cost = lambda z: 100.0 * abs(z[1] - 1.0) ** 3  # noqa: E731
    flat = _profile_flat(_evaluate(cost), np.ones(2), _problem(2), np.array([True, True]), 0.0, 1.0)
    assert flat.tolist() == [True, False]


def test_a_free_log_is_simulated_free_only_while_the_piston_slides():
    """The guide's windows: rest -> slide -> stop -> slide. The rest before each slide is a still window
    (prescribed standing piston, the hold penalty among its outputs), each slide from rest is chained
    to it (no new unknowns, single shooting), the slow windows fit the pressures, the slides all
    channels."""
    from test_identify import NOISE, PS, _add_noise

    from pgnn_casadi.identify import make_experiment
    from pgnn_casadi.identify._problem import HOLD, prepare
    from pgnn_casadi.plant import FreeCylinder, SpoolDynamics
    from pgnn_casadi.sim import SimulationSettings, Simulator

    spool = SpoolDynamics.second_order(60.0, 0.8)
    cfg = FreeCylinder(PS, spool=spool)
    sim = Simulator(cfg, SimulationSettings(fs=500.0, max_step=2.5e-4, error_control=None))
    u = np.r_[np.zeros(100), np.full(150, 14.0), np.zeros(150), np.full(150, -14.0)]
    tr = sim.run({"u": u}, x0=cfg.state(x=-0.1))
    tr = _add_noise(tr, np.random.default_rng(3), ("v_mm_s", "pA_bar", "pB_bar"))
    tr = tr.with_columns(x_mm=np.round(tr["x_mm"] * 1e3) / 1e3)  # a clean encoder, 1 um
    exp = make_experiment(
        tr,
        name="sg",
        fit=("v_mm_s", "pA_bar", "pB_bar"),
        noise=NOISE,
        initial_state={"v": 0.0},
        estimate_x0=("pA", "pB"),
    )
    wins = prepare(exp, PS, spool, 2.5e-4)
    slides = [d for d in wins if not d.at_rest]
    assert len(slides) == 2
    for d in wins:
        names = [exp.fit[j] for j in d.fit_rows]
        if d.at_rest:  # the logged motion drives it: an input, not a state
            assert "x" in d.config.input_names and "x" not in d.config.state_names
            assert {"pA_bar", "pB_bar"} <= set(names)
        else:
            assert "x" in d.config.state_names and names == list(exp.fit)
    for d in slides:
        k = wins.index(d)
        assert k > 0 and d.chained and d.est_idx == ()  # continues the rest before it
        before = wins[k - 1]
        assert before.at_rest and HOLD in before.out_idx  # a still window: friction must hold it
        assert np.ptp(before.W[before.config.input_names.index("x")]) == 0.0  # standing


def test_a_matrix_singular_in_every_parameter_is_left_to_the_profile(monkeypatch):
    """A Gauss-Newton matrix whose near-null direction gives every parameter a share (as the F_s0-c_s
    valley at a kink of the stick band does) is not "the outputs do not depend on them": the profile
    test finds the cost rising in each parameter, so each interval is unknown with that reason and
    none is called not identifiable (the covariance is forced singular here, on a real fit)."""
    from test_identify import PS, TRUTH, blocked_experiment, step_experiments

    from pgnn_casadi.identify import FitOptions, IdentificationJob, _fit, identify

    real = _fit.covariance
    monkeypatch.setattr(_fit, "covariance", lambda H, C, nt: (real(H, C, nt)[0], np.ones(nt, dtype=bool)))
    rng = np.random.default_rng(5)
    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=150, amps=(10.0, 20.0), rng=rng)
    exps.append(blocked_experiment(fs=500.0, max_step=2.5e-4, seg=80, rng=rng))
    free = ("sigma", "F_c0", "C_i")
    job = IdentificationJob.build(
        PS,
        free,
        exps,
        initial={n: 1.2 * TRUTH[n] for n in free},
        options=FitOptions(jit=False, max_step=2.5e-4, table_check=False),
    )
    res = identify(job)
    assert res.converged, res.message
    for n in free:
        lo, hi = res.ci95[n]
        assert math.isnan(lo) and math.isnan(hi), (n, lo, hi)  # unknown, not unbounded
        assert not any(w.startswith(f"{n} is not identifiable") for w in res.warnings), res.warnings
    text = " ".join(res.warnings)
    assert "singular in every parameter" not in text and "the cost rises when it moves" in text
    # the first warning gives the reason of every unknown interval, not only of the first parameter
    assert res.warnings[0].startswith("confidence intervals unknown:")
    assert all(f"singular in {n} but the cost rises" in res.warnings[0] for n in free), res.warnings[0]


@pytest.mark.slow
def test_intervals_cover_the_truth_at_their_nominal_rate_when_the_model_is_right():
    """Calibration of the 95 % intervals where the model is right (data from the fitted model itself,
    sensor noise as stated): over 20 noise seeds each of sigma, F_c0 and C_i lies inside its interval
    in at least 16 (80 %; 95 % expected), and the errors in units of the standard error have an rms
    between 0.5 and 1.5 (about 1 expected; twice too wide intervals give about 0.5, half as wide
    about 2). The foreign-data study, whose rig is not the model, misses that coverage: what is
    missing there is the bias of the mismatch, not a wrong interval formula."""
    from test_identify import BOUNDS5, PS, TRUTH, blocked_experiment, step_experiments

    from pgnn_casadi.identify import FitOptions, IdentificationJob, identify

    free = ("sigma", "F_c0", "C_i")
    z = {n: [] for n in free}
    for seed in range(1, 21):
        rng = np.random.default_rng(seed)
        exps = step_experiments(fs=500.0, max_step=2.5e-4, n=150, amps=(10.0, -10.0, 20.0), rng=rng)
        exps.append(blocked_experiment(fs=500.0, max_step=2.5e-4, seg=80, rng=rng))
        job = IdentificationJob.build(
            PS,
            free,
            exps,
            initial={n: 1.2 * TRUTH[n] for n in free},
            bounds={n: BOUNDS5[n] for n in free},
            options=FitOptions(jit=False, max_step=2.5e-4, table_check=False),
        )
        res = identify(job)
        assert res.converged, (seed, res.message)
        for n in free:
            lo, hi = res.ci95[n]
            assert math.isfinite(lo) and math.isfinite(hi), (seed, n, res.warnings)
            z[n].append((res.estimates[n] - TRUTH[n]) / res.std_error[n])
    for n in free:
        covered = int(np.sum(np.abs(np.array(z[n])) <= 1.96))
        assert covered >= 16, (n, covered, np.round(z[n], 2))
    rms = float(np.sqrt(np.mean(np.concatenate([np.array(v) for v in z.values()]) ** 2)))
    assert 0.5 <= rms <= 1.5, rms
