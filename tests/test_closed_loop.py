"""The Fig. 8 controller, the closed-loop experiments, ISE, the OOD and Monte-Carlo studies, the CLI.

The models are small (one PGNN data stroke of the virtual rig, two epochs; the benchmark NN on a
coarse speed x force grid of steady openings from the model's steady-state solve), trained once
per module. The reference implementations (controller step, the plain Python closed loop, ISE)
are written out here by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
from _by_hand import sample_by_hand

from pgnn_casadi.cli import main
from pgnn_casadi.closed_loop import (
    DEFAULT_SPEED_FILTER,
    ISE_UNIT,
    PAPER_ISE,
    ConstantForceSpeedSteps,
    ExperimentKind,
    ForceController,
    Perturbation,
    RandomForceRamps,
    SeedVariation,
    ise,
    monte_carlo,
    ood_study,
    run_experiment,
    seed_study,
)
from pgnn_casadi.errors import ConfigurationError
from pgnn_casadi.feedforward import FeedforwardKind
from pgnn_casadi.learn import (
    BenchmarkTable,
    LMSettings,
    PgnnProtocol,
    TorchFeedforward,
    TrainingSettings,
    benchmark_data,
    fit_physical_model,
    pgnn_dataset,
    recurrent_data,
    save_model,
    steady_opening,
    train_benchmark_nn,
    train_pgnn,
)
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import DiscreteInverse, ReducedModel
from pgnn_casadi.sim import FORCE_PI_GAINS, SimulationSettings, Simulator, VirtualRig

SHORT = RandomForceRamps(duration=1.0, settle=0.4)


@pytest.fixture(scope="module")
def rig() -> VirtualRig:
    return VirtualRig.ideal(paper_parameters())


@pytest.fixture(scope="module")
def models(rig):
    ps = rig.params
    data = recurrent_data(pgnn_dataset(rig, PgnnProtocol(strokes=1)), ps)
    theta = DiscreteInverse.from_reduced(ReducedModel.from_parameters(ps)).theta_phy
    v = np.repeat(np.array([10.0, 20.0, 30.0, 40.0, 50.0]) * 1e-3, 5)
    F = np.tile(np.array([1000.0, 2000.0, 3000.0, 4000.0, 5000.0]), 5)
    u = np.array([steady_opening(ps, vv, FF) for vv, FF in zip(v, F, strict=True)])
    table = BenchmarkTable(v, F, u, u)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {
            FeedforwardKind.PGNN: train_pgnn(data, theta, Ts=0.004, settings=TrainingSettings(epochs=2)),
            FeedforwardKind.PHYSICAL: fit_physical_model(data, Ts=0.004),
            FeedforwardKind.BENCHMARK_NN: train_benchmark_nn(benchmark_data(table), settings=LMSettings(epochs=15)),
        }


# ----------------------------------------------------------------------------- controller
def _pi_by_hand(e: float, u_ff: float, integ: float) -> tuple[float, float]:
    g = FORCE_PI_GAINS
    v = g.kp * e + g.ki * integ + u_ff
    u = min(max(v, g.u_min), g.u_max)
    hold = (v >= g.u_max and e > 0) or (v <= g.u_min and e < 0)
    return u, integ if hold else integ + g.Ts * e


def test_recurrent_controller_step_by_hand(models, rig) -> None:
    spec = models[FeedforwardKind.PGNN].spec
    A = rig.params.A_bar
    fc = ForceController(A_bar=A, feedforward=spec)
    assert fc.measured == ("F",) and fc.state_names[0] == "I" and len(fc.state_names) == 5
    f = fc.function()
    c = np.array([0.3, 3000.0 / A, 2900.0 / A, 2800.0 / A, 11.0])
    y, r = 2950.0, np.array([3050.0, 3100.0])
    u, c_next, log = (np.array(o).ravel() for o in f(y, r, c))
    x = np.array([r[1] / A, *c[1:]])
    u_ff = float(np.clip(spec.evaluate(x), spec.u_min, spec.u_max))
    u_hand, I_hand = _pi_by_hand(r[0] - y, u_ff, c[0])
    assert float(u[0]) == pytest.approx(u_hand, abs=1e-12)
    np.testing.assert_allclose(c_next, [I_hand, r[1] / A, c[1], c[2], u_ff], rtol=1e-14, atol=1e-12)
    assert log[0] == pytest.approx(u_ff, abs=1e-12)  # u_ff
    assert log[1] == pytest.approx(u_hand - u_ff, abs=1e-12)  # u_fb
    assert log[2] == pytest.approx(r[0] / A, rel=1e-14)  # pL_ref = F_ref / A_bar
    assert log[3] + log[4] == pytest.approx(float(spec.evaluate(x)), abs=1e-10)  # u_phy + u_nn


def test_benchmark_controller_uses_speed_and_desired_force(models, rig) -> None:
    spec = models[FeedforwardKind.BENCHMARK_NN].spec
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=spec, speed_filter=0.0)
    assert fc.measured == ("F", "v") and fc.state_names == ("I",)
    u, c_next, log = (np.array(o).ravel() for o in fc.function()([2000.0, 0.03], [2500.0, 9e9], [0.1]))
    u_ff = float(spec.evaluate(np.array([0.03, 2500.0])))
    u_hand, I_hand = _pi_by_hand(500.0, u_ff, 0.1)
    assert float(u[0]) == pytest.approx(u_hand, abs=1e-12)
    assert float(c_next[0]) == pytest.approx(I_hand, abs=1e-15)
    assert float(log[0]) == pytest.approx(u_ff, abs=1e-12)  # the look-ahead is not used


def test_benchmark_speed_filter_is_a_first_order_low_pass(models, rig) -> None:
    """Default: v_f[k] = v_f[k-1] + Ts/(tau + Ts) (v[k] - v_f[k-1]), tau = 20 ms, fed to the NN."""
    spec = models[FeedforwardKind.BENCHMARK_NN].spec
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=spec)
    assert fc.speed_filter == DEFAULT_SPEED_FILTER == 0.020
    assert fc.state_names == ("I", "v_filtered") and fc.initial_state(1000.0).tolist() == [0.0, 0.0]
    f = fc.function()
    c = np.array([0.1, 0.010])
    a = 0.004 / (0.020 + 0.004)
    for v in (0.03, 0.03, -0.01, 0.02):
        u, c_next, log = (np.array(o).ravel() for o in f([2000.0, v], [2500.0, 9e9], c))
        v_f = c[1] + a * (v - c[1])
        u_ff = float(spec.evaluate(np.array([v_f, 2500.0])))
        u_hand, I_hand = _pi_by_hand(500.0, u_ff, c[0])
        assert float(log[0]) == pytest.approx(u_ff, abs=1e-12)
        assert float(u[0]) == pytest.approx(u_hand, abs=1e-12)
        np.testing.assert_allclose(c_next, [I_hand, v_f], rtol=1e-14)
        c = c_next
    # a step of the raw speed reaches 1 - 1/e of its size after about tau
    n = round(0.020 / 0.004)
    assert 1 - (1 - a) ** n == pytest.approx(1 - math.exp(-1), abs=0.05)
    with pytest.raises(ConfigurationError, match="speed_filter"):
        ForceController(A_bar=rig.params.A_bar, feedforward=spec, speed_filter=-1.0)


def test_pi_saturates_and_holds_the_integrator(rig) -> None:
    f = ForceController(A_bar=rig.params.A_bar).function()
    u, c_next, _ = f(0.0, [1e6, 1e6], [10.0])  # huge error: saturated at +100 %, integrator held
    assert float(u) == 100.0 and float(c_next) == 10.0
    u, c_next, _ = f(1e6, [0.0, 0.0], [10.0])  # saturated low, error negative: held
    assert float(u) == -100.0 and float(c_next) == 10.0


def test_fixed_point_of_the_physical_feedforward(models, rig) -> None:
    spec = models[FeedforwardKind.PHYSICAL].spec
    th = spec.theta_phy
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=spec)
    pL = 3000.0 / rig.params.A_bar
    closed_form = (th[:4].sum() * pL + th[5]) / (1.0 - th[4])  # u = theta . [pL x4, u, 1]
    assert fc.feedforward_fixed_point(3000.0, iterations=5000) == pytest.approx(closed_form, rel=1e-9)
    c0 = fc.initial_state(3000.0)
    assert c0[0] == 0.0 and c0[1:4].tolist() == [pL] * 3


def test_feedforward_rate_must_match_the_pi(models, rig) -> None:
    spec = dataclasses.replace(models[FeedforwardKind.PHYSICAL].spec, Ts=0.002)
    with pytest.raises(ConfigurationError, match="Ts"):
        ForceController(A_bar=rig.params.A_bar, feedforward=spec)


# ----------------------------------------------------------------------------- acceptance check 2
def _python_loop(rig, spec, prof, noise_seed, speed_filter=DEFAULT_SPEED_FILTER, casadi_ff=False):
    """Plain step-by-step loop: torch feedforward (float64 copy), the simulator's RK4 step, PI.

    Each 4 ms sample is the error control's coarse step where its estimate allows (the default
    settings), else the sub-steps (each first one step of the pair, refined where rejected), one
    Function call at a time (:func:`_by_hand.sample_by_hand`: the same arithmetic as the sample
    step; the unrolled, CSE-simplified ``Simulator.step`` rounds differently, and the
    discontinuous friction at break-away turns 1e-16 into 1e-2 N).
    """
    cfg = rig.configuration()
    sim = Simulator(cfg, SimulationSettings(fs=250.0))
    out = cfg.output
    p = rig.p()
    A = rig.params.A_bar
    torch_ff = TorchFeedforward(spec, dtype="float64") if spec is not None else None
    noise = rig.measurement_noise(prof.n, seed=noise_seed)
    iF, iv = cfg.output_index("F"), cfg.output_index("v")
    nF, nv = noise.get("F", np.zeros(prof.n)), noise.get("v", np.zeros(prof.n))
    ps = rig.params
    pB = 10e5
    pA = (prof.F_ref[0] + pB * ps.A_B) / ps.A_A
    x = cfg.state(x=prof.x0, pA=pA, pB=pB, pA2=pA, pB2=pB)
    fc = ForceController(A_bar=A, feedforward=None if spec is None else spec.spec, speed_filter=speed_filter)
    c = fc.initial_state(float(prof.F_ref[0]))
    integ, hist = float(c[0]), [float(v) for v in c[1:]]
    a_f, v_f = fc.gains.Ts / (fc.speed_filter + fc.gains.Ts), 0.0  # the benchmark NN's speed filter
    filtered = fc.speed_filter > 0
    F_log, u_log = np.empty(prof.n), np.empty(prof.n)
    for k in range(prof.n):
        w = np.array([0.0, prof.v_ref[k]])
        y = np.array(out(x, w, p)).ravel()
        F_meas, v_meas = y[iF] + nF[k], y[iv] + nv[k]
        if spec is None:
            u_ff = 0.0
        elif spec.spec.recurrent:
            pL_next = prof.F_ref[k + 1] / A
            if casadi_ff:  # the exported ff_step in place of torch (same arithmetic as the graph)
                u_ff = float(spec.spec.step_function()(np.array([pL_next, *hist[:3]]), hist[3])[0])
            else:
                u_ff = float(torch_ff(np.array([[pL_next, *hist]]))[0])
            u_ff = min(max(u_ff, spec.spec.u_min), spec.spec.u_max)
            hist = [pL_next, hist[0], hist[1], u_ff]
        else:
            v_f = v_f + a_f * (v_meas - v_f) if filtered else v_meas
            if casadi_ff:  # the exported ff_step in place of torch (same arithmetic as the graph)
                u_nn = float(spec.spec.step_function()(v_f, prof.F_ref[k])[0])
            else:
                u_nn = float(torch_ff(np.array([[v_f, prof.F_ref[k]]]))[0])
            u_ff = min(max(u_nn, -100.0), 100.0)
        u, integ = _pi_by_hand(prof.F_ref[k] - F_meas, u_ff, integ)
        F_log[k], u_log[k] = F_meas, u
        wk = np.array([u, prof.v_ref[k]])
        x = sample_by_hand(sim, x, wk, p)  # the coarse step where its estimate allows, else the sub-steps
    return F_log, u_log


@pytest.mark.parametrize("kind", [FeedforwardKind.PGNN, FeedforwardKind.BENCHMARK_NN, None])
def test_casadi_closed_loop_equals_python_loop(models, rig, kind) -> None:
    """Acceptance check 2: the one-graph closed loop equals a plain Python loop to 1e-8 (relative),
    on the virtual rig (spool, identical sensor noise)."""
    m = None if kind is None else models[kind]
    # The benchmark NN runs on the raw speed here: torch and CasADi round its sums differently
    # (1 ulp), and the filtered speed carries that into the break-away from rest, where the
    # friction's stick band amplifies it ~30x per sample. The filter itself is checked against its
    # recursion by hand (test_benchmark_speed_filter_is_a_first_order_low_pass).
    # With the refined error control (the default since 2026-12-16) the benchmark NN's 1-ulp torch
    # rounding grew to 4e-8 of the force by the break-away (more steps through the stick band), so
    # its Python loop evaluates the exported ff_step, as the bitwise stick-slip loop does; the
    # network itself equals float64 torch to 1e-12 (tests/test_export_casadi.py).
    casadi_ff = kind is FeedforwardKind.BENCHMARK_NN
    res = run_experiment(SHORT, {"ctl": None if m is None else m.spec}, rig, noise_seed=9, speed_filter=0.0)
    tr = res.runs[0].trajectory
    prof = SHORT.profile(rig.params.stroke, fs=250.0, period=1)
    F_py, u_py = _python_loop(rig, m, prof, noise_seed=9, speed_filter=0.0, casadi_ff=casadi_ff)
    F_ca, u_ca = tr["F_N"], tr["u_pct"]
    assert np.max(np.abs(F_ca - F_py)) <= 1e-8 * np.max(np.abs(F_py))
    assert np.max(np.abs(u_ca - u_py)) <= 1e-8 * max(1.0, np.max(np.abs(u_py)))
    assert np.ptp(F_py) > 100.0  # a real transient, not a constant


def test_closed_loop_with_filtered_benchmark_speed_equals_python_loop(models, rig) -> None:
    """The default configuration (20 ms speed low-pass) against the Python loop with the filter
    written out; the network is evaluated by its exported ff_step, whose equality with torch is
    acceptance check 1, so that torch's different summation order is not amplified at break-away."""
    m = models[FeedforwardKind.BENCHMARK_NN]
    res = run_experiment(SHORT, {"ctl": m.spec}, rig, noise_seed=9)
    tr = res.runs[0].trajectory
    prof = SHORT.profile(rig.params.stroke, fs=250.0, period=1)
    F_py, u_py = _python_loop(rig, m, prof, noise_seed=9, casadi_ff=True)
    assert np.max(np.abs(tr["F_N"] - F_py)) <= 1e-8 * np.max(np.abs(F_py))
    assert np.max(np.abs(tr["u_pct"] - u_py)) <= 1e-8 * max(1.0, np.max(np.abs(u_py)))
    # and the filter matters: the raw-speed run differs
    raw = run_experiment(SHORT, {"ctl": m.spec}, rig, noise_seed=9, speed_filter=0.0).runs[0].trajectory
    assert np.max(np.abs(raw["u_pct"] - tr["u_pct"])) > 1e-3


def test_closed_loop_equals_python_loop_bitwise_through_stick_slip(models, rig) -> None:
    """With the same arithmetic (the linear physical model by its exported ff_step), the two loops
    agree even through the stick-slip limit cycle of the rig at low speed, where any rounding
    difference is amplified about 1000x per sample (torch and CasADi may round the model's sums
    differently by 1 ulp, depending on its coefficients)."""
    m = models[FeedforwardKind.PHYSICAL]
    exp = ConstantForceSpeedSteps(settle=0.4, n_steps=2, step_time=0.3, hold_end=0.0)
    tr = run_experiment(exp, {"ctl": m.spec}, rig, noise_seed=9).runs[0].trajectory
    prof = exp.profile(rig.params.stroke, fs=250.0, period=1)
    F_py, u_py = _python_loop(rig, m, prof, noise_seed=9, casadi_ff=True)
    assert np.max(np.abs(tr["F_N"] - F_py)) <= 1e-8 * np.max(np.abs(F_py))
    assert np.max(np.abs(tr["u_pct"] - u_py)) <= 1e-8 * max(1.0, np.max(np.abs(u_py)))
    assert np.std(tr["v_mm_s"]) > 0.5  # the piston does stick and slip here


# ----------------------------------------------------------------------------- experiments, ISE
def test_ise_by_hand() -> None:
    F_ref = np.array([1000.0, 2000.0, 3000.0])
    F = np.array([900.0, 2100.0, 3000.0])
    assert ise(F_ref, F, dt=0.004) == pytest.approx((0.1**2 + 0.1**2) * 0.004, rel=1e-14)
    assert ISE_UNIT == "kN^2 s"


def test_speed_stair_resembles_a_linear_change(rig) -> None:
    exp = ConstantForceSpeedSteps()
    prof = exp.profile(rig.params.stroke, fs=250.0, period=1)
    a, b = prof.window
    v = prof.v_ref[a:b]
    assert np.all(prof.v_ref[:a] == 0.0)
    assert np.unique(v).size == exp.n_steps and v.max() == pytest.approx(0.020)
    assert np.all(np.diff(v) >= 0)
    t = np.arange(v.size)
    ramp = t <= exp.n_steps * exp.step_time * 250 - 1
    assert np.corrcoef(t[ramp], v[ramp])[0, 1] > 0.99
    assert np.all(prof.F_ref == 1000.0) and prof.F_ref.size == prof.n_periods + 1


def test_force_ramps_profile_and_travel_check(rig) -> None:
    prof = RandomForceRamps().profile(rig.params.stroke, fs=250.0, period=1)
    a, b = prof.window
    assert (b - a) == 6.0 * 250 and a == 250
    assert prof.F_ref.min() >= 1000.0 and prof.F_ref.max() <= 5000.0
    assert np.ptp(prof.F_ref[a:b]) > 1000.0
    assert prof.v_ref[a:].min() == pytest.approx(0.040)
    R = prof.reference()
    np.testing.assert_array_equal(R[1:, 0], R[:-1, 1])  # look-ahead: r[k][1] = F_ref[k+1]
    with pytest.raises(ConfigurationError, match="travel"):
        RandomForceRamps(speed=0.05, duration=8.0).profile(rig.params.stroke, fs=250.0, period=1)
    assert ExperimentKind.parse("3.2.2") is ExperimentKind.FORCE_RAMPS
    with pytest.raises(ConfigurationError, match="constant-force"):
        ExperimentKind.parse("3.2.3")


def test_experiment_result_ise_window_and_dict(models, rig) -> None:
    res = run_experiment(SHORT, {"PI": None, "PI + physical model": models[FeedforwardKind.PHYSICAL].spec}, rig)
    windows = {r.window for r in res.runs}
    assert windows == {(0.4, 1.4)}
    for run in res.runs:
        tr = run.trajectory
        sel = (tr.t >= run.window[0] - 1e-9) & (tr.t < run.window[1] - 1e-9)
        hand = np.sum(((tr["F_ref_N"][sel] - tr["F_true_N"][sel]) * 1e-3) ** 2) / 250.0
        assert run.ise == pytest.approx(hand, rel=1e-12)
        # F_true is the force without the sensor noise the controller saw
        assert 0 < np.std(tr["F_N"] - tr["F_true_N"]) < 100.0
    d = json.loads(json.dumps(res.to_dict()))
    assert d["ise_unit"] == "kN^2 s" and d["ise_ratio_to_pi"]["PI"] == 1.0
    assert d["paper_ise"] == PAPER_ISE["3.2.2"]
    assert d["runs"][1]["recursion_slope"] is not None and d["runs"][0]["recursion_slope"] is None


def test_ood_study_table(models, rig) -> None:
    ffs = {"PI": None, "PI + PGNN": models[FeedforwardKind.PGNN].spec}
    o = ood_study(
        ffs,
        rig,
        speeds=(0.02, 0.04),
        force_ranges=(("forces above", (5000.0, 6000.0)),),
        base=RandomForceRamps(duration=0.6, settle=0.2),
    )
    assert o.ise.shape == (3, 2) and np.all(o.ise > 0)
    assert [c.in_distribution for c in o.conditions] == [False, True, False]
    np.testing.assert_allclose(o.ratio_to("PI")[:, 0], 1.0)
    single = run_experiment(RandomForceRamps(duration=0.6, settle=0.2, speed=0.02), ffs, rig)
    np.testing.assert_allclose(o.ise[0], list(single.ise.values()), rtol=1e-12)
    md = o.markdown()
    assert md.count("\n") == 4 and "(training)" in md
    assert json.loads(json.dumps(o.to_dict()))["conditions"][2]["force_range_N"] == [5000.0, 6000.0]


def test_ood_over_draws_is_the_median_of_single_runs(models, rig) -> None:
    ffs = {"PI": None, "PI + PGNN": models[FeedforwardKind.PGNN].spec}
    base = RandomForceRamps(duration=0.6, settle=0.2)
    o = ood_study(ffs, rig, speeds=(0.04,), force_ranges=(), base=base, seeds=(1, 2, 3))
    runs = np.array(
        [list(run_experiment(dataclasses.replace(base, seed=sd), ffs, rig).ise.values()) for sd in (1, 2, 3)]
    )
    np.testing.assert_allclose(o.samples[0], runs, rtol=1e-12)
    np.testing.assert_allclose(o.ise[0], np.median(runs, axis=0), rtol=1e-12)
    np.testing.assert_allclose(o.ise_p95[0], np.quantile(runs, 0.95, axis=0), rtol=1e-12)
    row = o.to_dict()["conditions"][0]
    assert row["ise_p95"]["PI + PGNN"] >= row["ise"]["PI + PGNN"]
    r = runs[:, 1] / runs[:, 0]
    assert row["ratio_to_pi_summary"]["PI + PGNN"]["median"] == pytest.approx(np.median(r), rel=1e-12)
    assert row["ratio_to_pi_summary"]["PI + PGNN"]["max"] == pytest.approx(r.max(), rel=1e-12)


def test_ratio_summary_by_hand() -> None:
    from pgnn_casadi.closed_loop import ratio_summary

    ise = np.array([[2.0, 1.0], [4.0, 1.0], [1.0, 1.0], [8.0, 2.0], [5.0, np.nan]])
    q = ratio_summary(ise, ("PI", "ff"))
    r = np.array([0.5, 0.25, 1.0, 0.25])  # the NaN draw left out
    assert q["ff"] == pytest.approx(
        {"median": 0.375, "p05": np.quantile(r, 0.05), "p95": np.quantile(r, 0.95), "max": 1.0}
    )
    assert q["PI"] == {"median": 1.0, "p05": 1.0, "p95": 1.0, "max": 1.0}


def test_seed_study_equals_single_runs_and_pools(models, rig) -> None:
    ffs = {"PI": None, "PI + physical model": models[FeedforwardKind.PHYSICAL].spec}
    base = RandomForceRamps(duration=0.6, settle=0.2)
    st = seed_study(base, ffs, rig, seeds=(1, 2))
    for i, sd in enumerate((1, 2)):
        single = run_experiment(dataclasses.replace(base, seed=sd), ffs, rig)
        np.testing.assert_allclose(st.ise[i], list(single.ise.values()), rtol=1e-12)
    pooled = st.pooled_ratio_to("PI")["PI + physical model"]
    assert pooled == pytest.approx(st.ise[:, 1].sum() / st.ise[:, 0].sum(), rel=1e-14)
    noise = seed_study(base, ffs, rig, seeds=(3, 4), variation=SeedVariation.NOISE)
    assert noise.ise[0, 0] != noise.ise[1, 0]
    assert json.loads(json.dumps(noise.to_dict()))["variation"] == "noise"
    with pytest.raises(ConfigurationError, match="RandomForceRamps"):
        seed_study(ConstantForceSpeedSteps(), ffs, rig, seeds=(1,))


def test_monte_carlo_map_equals_individual_perturbed_rigs(models, rig) -> None:
    """The mapped evaluation over p equals separate runs on rigs built from perturbed parameter sets."""
    ffs = {"PI": None, "PI + physical model": models[FeedforwardKind.PHYSICAL].spec}
    exp = RandomForceRamps(duration=0.6, settle=0.2)
    mc = monte_carlo(ffs, rig, n=3, experiment=exp, seed=4)
    assert mc.ise.shape == (3, 2) and np.all(np.isfinite(mc.ise))
    f = mc.factors
    assert np.all((f["beta"] >= 0.7) & (f["beta"] <= 1.3)) and np.all((f["C_i"] >= 0.5) & (f["C_i"] <= 2))
    for i in range(3):
        ps = rig.params
        pert = ps.replace(
            beta=ps.beta * f["beta"][i],
            sigma=ps.sigma * f["sigma"][i],
            F_c0=ps.F_c0 * f["F_c0"][i],
            F_s0=ps.F_s0 * f["F_s0"][i],
            C_i=ps.C_i * f["C_i"][i],
        )
        rig_i = dataclasses.replace(rig, params=pert, valve_gain=f["valve_gain"][i])
        single = run_experiment(exp, ffs, rig_i)
        np.testing.assert_allclose(mc.ise[i], list(single.ise.values()), rtol=1e-9)
    nominal = run_experiment(exp, ffs, rig).ise
    assert mc.nominal_ise == pytest.approx(nominal, rel=1e-12)
    st = mc.stats()
    assert st["PI"]["q05"] <= st["PI"]["median"] <= st["PI"]["q95"]
    with pytest.raises(ConfigurationError):
        Perturbation(beta=1.5)


# ----------------------------------------------------------------------------- CLI, plots
def test_cli_closed_loop(models, rig, tmp_path, capsys) -> None:
    mdir = save_model(models[FeedforwardKind.PHYSICAL], tmp_path / "phys")
    out = tmp_path / "run"
    args = [
        "closed-loop",
        "force-ramps",
        "--ff",
        "none",
        "--ff",
        "physical",
        "--model",
        str(mdir),
        "--out",
        str(out),
        "--duration",
        "0.6",
        "--rig",
        "ideal",
    ]
    assert main(args) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "ise.json" in names and "pi.csv" in names and "pi_physical_model.csv" in names
    assert "force-ramps_force.png" in names
    d = json.loads((out / "ise.json").read_text())
    direct = run_experiment(
        RandomForceRamps(duration=0.6), {"PI": None, "PI + physical model": models[FeedforwardKind.PHYSICAL].spec}, rig
    )
    assert d["ise"] == pytest.approx(direct.ise, rel=1e-12)
    assert "ratio to PI" in capsys.readouterr().out
    assert main(args) == 2  # exists: refuses without --force
    # --draws: the same rows over ramp seeds 11.., summarised as ratios to the PI
    rows = args[:8]  # closed-loop force-ramps --ff none --ff physical --model DIR
    assert rows[-1] == str(mdir)
    assert main([*rows, "--duration", "0.6", "--rig", "ideal", "--draws", "3", "--out", str(tmp_path / "draws")]) == 0
    dr = json.loads((tmp_path / "draws" / "draws.json").read_text())
    assert dr["seeds"] == [11, 12, 13] and dr["variation"] == "ramps"
    st = seed_study(
        RandomForceRamps(duration=0.6),
        {"PI": None, "PI + physical model": models[FeedforwardKind.PHYSICAL].spec},
        rig,
        seeds=(11, 12, 13),
        settings=SimulationSettings(fs=250.0),
    )
    assert dr["ise"]["PI + physical model"] == pytest.approx(st.ise[:, 1].tolist(), rel=1e-12)
    assert set(dr["ratio_to_pi_summary"]["PI + physical model"]) == {"median", "p05", "p95", "max"}
    assert "over 3 draws of the ramps" in capsys.readouterr().out
    assert main([*rows, "--draws", "1", "--out", str(tmp_path / "d1")]) == 2
    assert main(["closed-loop", "force-ramps", "--ff", "pgnn", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert main(["closed-loop", "3.2.7", "--out", str(tmp_path / "y")]) == 2


@pytest.mark.slow
def test_cli_closed_loop_two_models_of_one_kind_and_speed_filter(models, rig, tmp_path) -> None:
    """A second row of one kind is named by its model directory; --speed-filter reaches the run."""
    a = save_model(models[FeedforwardKind.PHYSICAL], tmp_path / "phys_a")
    b = save_model(models[FeedforwardKind.PHYSICAL], tmp_path / "phys_b")
    bench = save_model(models[FeedforwardKind.BENCHMARK_NN], tmp_path / "bench")
    out = tmp_path / "run"
    assert (
        main(
            [
                "closed-loop",
                "force-ramps",
                "--ff",
                "physical",
                "--model",
                str(a),
                "--ff",
                "physical",
                "--model",
                str(b),
                "--ff",
                "benchmark",
                "--model",
                str(bench),
                "--speed-filter",
                "0",
                "--out",
                str(out),
                "--duration",
                "0.4",
                "--rig",
                "ideal",
            ]
        )
        == 0
    )
    d = json.loads((out / "ise.json").read_text())
    assert list(d["ise"]) == ["PI + physical model", "PI + physical model (phys_b)", "PI + benchmark NN"]
    assert d["ise"]["PI + physical model"] == d["ise"]["PI + physical model (phys_b)"]
    assert d["benchmark_speed_filter_s"] == 0.0
    direct = run_experiment(
        RandomForceRamps(duration=0.4), {"b": models[FeedforwardKind.BENCHMARK_NN].spec}, rig, speed_filter=0.0
    )
    assert d["ise"]["PI + benchmark NN"] == pytest.approx(direct.ise["b"], rel=1e-12)
    # --speed and --speed-filter: a bare number in mm/s and ms, or a value with its unit
    runs = {}
    for tag, extra in (
        ("bare", ["--speed", "30", "--speed-filter", "10"]),
        ("units", ["--speed", "0.03 m/s", "--speed-filter", "0.01 s"]),
    ):
        assert (
            main(
                [
                    "closed-loop",
                    "force-ramps",
                    "--ff",
                    "benchmark",
                    "--model",
                    str(bench),
                    *extra,
                    "--out",
                    str(tmp_path / tag),
                    "--duration",
                    "0.4",
                ]
            )
            == 0
        )
        runs[tag] = json.loads((tmp_path / tag / "ise.json").read_text())
    assert runs["bare"]["ise"] == runs["units"]["ise"] and runs["bare"]["experiment"]["speed"] == 0.03
    assert runs["units"]["benchmark_speed_filter_s"] == pytest.approx(0.01, rel=1e-15)
    assert main(["closed-loop", "force-ramps", "--speed", "30 bar", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_rows_whose_names_slug_alike_get_their_own_logs(models, rig, tmp_path) -> None:
    from pgnn_casadi.closed_loop import run_slugs, write_experiment

    spec = models[FeedforwardKind.PHYSICAL].spec
    res = run_experiment(
        dataclasses.replace(SHORT, duration=0.2),
        {"PI + m (a b)": spec, "PI + m (a-b)": spec, "PI + m (a_b)": spec},
        rig,
    )
    assert list(run_slugs(res).values()) == ["pi_m_a_b", "pi_m_a_b_2", "pi_m_a_b_3"]
    names = {p.name for p in write_experiment(res, tmp_path)}
    assert {"pi_m_a_b.csv", "pi_m_a_b_2.csv", "pi_m_a_b_3.csv", "ise.json"} <= names


@pytest.mark.parametrize("opt", ["--seed", "--noise-seed"])
def test_cli_closed_loop_refuses_negative_seeds(tmp_path, capsys, opt) -> None:
    assert main(["closed-loop", "force-ramps", opt, "-1", "--out", str(tmp_path / "o")]) == 2
    assert "give a non-negative integer" in capsys.readouterr().err


def test_cli_closed_loop_refuses_a_model_trained_for_another_cylinder(models, tmp_path, capsys) -> None:
    from pgnn_casadi.learn import plant_record

    other = dataclasses.replace(paper_parameters(), A_A=2000e-6, A_B=1000e-6, V_A0=3.4e-4, V_B0=1.7e-4, name="big")
    d = save_model(models[FeedforwardKind.PHYSICAL], tmp_path / "big", plant=plant_record(other))
    out = tmp_path / "run"
    assert (
        main(
            [
                "closed-loop",
                "force-ramps",
                "--ff",
                "physical",
                "--model",
                str(d),
                "--out",
                str(out),
                "--duration",
                "0.4",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "trained for A_bar = 1500 mm^2" in err and "'big'" in err and "936.5 mm^2" in err
    assert not out.exists()
    ok = save_model(models[FeedforwardKind.PHYSICAL], tmp_path / "ok", plant=plant_record(paper_parameters()))
    assert (
        main(
            [
                "closed-loop",
                "force-ramps",
                "--ff",
                "physical",
                "--model",
                str(ok),
                "--out",
                str(out),
                "--duration",
                "0.4",
            ]
        )
        == 0
    )
    assert "warning" not in capsys.readouterr().err
    hi = save_model(
        models[FeedforwardKind.PHYSICAL],
        tmp_path / "hi",
        plant=plant_record(dataclasses.replace(paper_parameters(), p_S=100e5)),
    )
    assert (
        main(
            [
                "closed-loop",
                "force-ramps",
                "--ff",
                "physical",
                "--model",
                str(hi),
                "--out",
                str(out),
                "--duration",
                "0.4",
                "--force",
            ]
        )
        == 0
    )
    assert "was trained for p_S = 100 bar, the rig has 55 bar" in capsys.readouterr().err


def test_plots_are_small_pngs(models, rig, tmp_path) -> None:
    from pgnn_casadi.plots.closed_loop import plot_experiment, plot_monte_carlo, plot_ood

    ffs = {"PI": None, "PI + PGNN": models[FeedforwardKind.PGNN].spec}
    res = run_experiment(dataclasses.replace(SHORT, duration=0.6), ffs, rig)
    paths = list(plot_experiment(res, tmp_path, prefix="t"))
    o = ood_study(ffs, rig, speeds=(0.04,), force_ranges=(), base=RandomForceRamps(duration=0.4, settle=0.2))
    paths.append(plot_ood(o, tmp_path / "ood.png"))
    mc = monte_carlo(ffs, rig, n=2, experiment=RandomForceRamps(duration=0.4, settle=0.2))
    paths.append(plot_monte_carlo(mc, tmp_path / "mc.png"))
    for p in paths:
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size < 300_000


def test_pressure_sensors_saturate_at_zero_absolute(rig) -> None:
    """Noise on a pressure near 0 bar must not log a negative absolute pressure (read_log refuses
    those); the force channel keeps F_true + noise, so the ISE still sees the true force."""
    import casadi as ca

    sim = Simulator(rig.configuration(), SimulationSettings(fs=250.0))
    names = rig.configuration().output_names
    y = np.zeros(len(names))
    y[names.index("pB2")], y[names.index("pA")], y[names.index("F")] = 0.05e5, 30e5, 2000.0
    n = np.zeros(len(names))
    n[names.index("pB2")], n[names.index("pA")], n[names.index("F")] = -0.2e5, -0.2e5, 7.0
    out = np.array(sim._sensors(ca.DM(y), ca.DM(n))).ravel()
    assert out[names.index("pB2")] == 0.0  # 0.05 bar - 0.2 bar noise: reads 0, not -0.15
    assert out[names.index("pA")] == pytest.approx(29.8e5, rel=1e-15)
    assert out[names.index("F")] == 2007.0


def test_feedforward_floor_learns_an_opening_the_pi_no_longer_has_to_find(rig) -> None:
    """ILC on the noise-free rig: the scored ISE falls well below the PI's, the best iterate is kept, and
    replaying it through the same loop gives the same ISE (an independent run)."""
    from pgnn_casadi.closed_loop import feedforward_floor
    from pgnn_casadi.closed_loop._experiments import Runner, default_settings, ise
    from pgnn_casadi.closed_loop._floor import _external_controller

    nominal = rig.nominal()
    exp = RandomForceRamps(duration=0.8, settle=0.2)
    f = feedforward_floor(exp, nominal, iterations=6, noise_seed=None, learn_noise_seed=None)
    assert f.ise_per_iteration[0] == pytest.approx(f.pi_ise)
    assert f.ratio_to_pi < 0.3 and f.ise == min(f.ise_per_iteration)
    pi_only = run_experiment(exp, {"PI": None}, nominal, noise_seed=None)
    assert f.pi_ise == pytest.approx(pi_only.ise["PI"], rel=1e-9)
    runner = Runner(nominal, default_settings(None, FORCE_PI_GAINS, nominal), FORCE_PI_GAINS)
    prof = exp.profile(nominal.params.stroke, fs=runner.fs, period=runner.period)
    loop = nominal.loop(_external_controller(FORCE_PI_GAINS, nominal.params.A_bar, runner.period), runner.settings)
    R0, W = runner.arrays(prof)
    res = loop.run(np.vstack([R0, f.u_ff[None, :]]), W, x0=runner.start(None, prof)[0], c0=np.zeros(1))
    a, b = prof.window
    again = ise(prof.F_ref_samples()[a:b], res.Y_true[loop.config.output_index("F"), a:b], dt=1 / prof.fs)
    assert again == pytest.approx(f.ise, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("noise_seed", [5, 6])
def test_error_control_changes_a_closed_loop_ise_no_more_than_the_fixed_step_does(noise_seed: int) -> None:
    """The 3.2.2 PI run on the realistic rig: the ISE with the default error control and with fixed
    RK4 steps of 0.125 ms both within 5 % of the run at 31.25 us (the stick-slip makes the ISE
    sensitive at the few-% level to any detail of the integration; docs/guides/simulation.md)."""
    from pgnn_casadi.sim import ErrorControl

    real = VirtualRig(paper_parameters())
    exp = RandomForceRamps()

    def run(**settings) -> float:
        st = SimulationSettings(fs=1000.0, jit=True, **settings)
        return run_experiment(exp, {"PI": None}, real, noise_seed=noise_seed, settings=st).ise["PI"]

    ref = run(error_control=None, max_step=3.125e-5)
    controlled, fixed = run(error_control=ErrorControl()), run(error_control=None)
    print(f"ISE: 31.25 us {ref:.6g}, error control {controlled:.6g}, 125 us {fixed:.6g}")
    assert abs(controlled / ref - 1.0) <= 0.05
    assert abs(fixed / ref - 1.0) <= 0.05
