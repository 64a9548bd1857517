"""Closed-loop speed with the PGNN feedforward: CasADi graph against a scipy ``solve_ivp`` loop.

Scenario: 60 s (5 s with ``--quick``), cylinder 2 at 40 mm/s reversing at +-150 mm, cylinder 1
force-controlled on random ramps between 1 and 5 kN by the Fig. 8 controller (PI + PGNN feedforward,
4 ms control period). The PGNN is trained here in a few seconds (one stroke, a few epochs: its
accuracy does not matter for timing); training time is not measured.

* Toolkit: the closed loop as one CasADi Function (:meth:`~pgnn_casadi.sim.RigLoop.horizon`: rig
  steps, PI, PGNN recurrence, ``mapaccum`` over the periods), JIT-compiled with the default settings
  (error control: one Merson step per sample where its estimate allows, else RK4 sub-steps of
  0.125 ms, each refined three levels deep where its own estimate rejects it); compile time
  reported separately, real-time factor
  from the best of 3 warm runs. ``realtime_factor`` is the realistic rig's (the default: its I/O
  chain, discrete velocity loop, supply state and 1 kHz sensor rate included);
  ``realtime_factor_ideal`` the ideal preset's (250 Hz, one sample per period, the earlier graph).
  Variants with coarser fixed RK4 steps on the realistic rig are reported too, and
  ``by_integrator`` holds ``rk4_error_control`` (the default), ``rk4_unrefined`` (the error
  control with ``refine=0``, the default before 2026-12-16), ``rk4`` and ``etdrk4`` (fixed
  sub-steps of 0.125 ms only).
* scipy, on the ideal preset: ``solve_ivp`` (RK45, rtol 1e-6, atol 1e-6 of each state's scale) on
  the same right-hand side, evaluated numerically through the configuration's CasADi ``rhs`` Function
  (buffer call), restarted every control period; the PI is computed in Python and the PGNN in torch
  (float32, as trained, :class:`~pgnn_casadi.learn.TorchFeedforward`) with its history kept in
  Python. ``speedup_vs_scipy`` compares it with the toolkit on the same (ideal) rig. With
  ``--quick`` scipy runs the first 2 s and its time is extrapolated per simulated second.

The two force traces are compared as a sanity check: they agree to a few mN in the median; they
differ by up to kilonewtons for a while after each stroke reversal, where the piston sticks and
slips (the discontinuous friction amplifies integrator and float32-vs-float64 feedforward
differences; see the closed-loop docs).

Goals (reported, not asserted): >= 1000x real time, >= 100x faster than scipy. Last stdout line:
``{"realtime_factor": .., "speedup_vs_scipy": .., ...}``.
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings
from typing import Any

import casadi as ca
import numpy as np
from _common import INTEGRATORS, BufferedFunction
from scipy.integrate import solve_ivp

from pgnn_casadi.closed_loop import ForceController
from pgnn_casadi.learn import PgnnProtocol, TorchFeedforward, TrainingSettings, pgnn_dataset, recurrent_data, train_pgnn
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import DiscreteInverse, ReducedModel
from pgnn_casadi.sim import (
    FORCE_PI_GAINS,
    ErrorControl,
    Integrator,
    SimulationSettings,
    Simulator,
    VirtualRig,
    evaluate,
    random_ramps,
    state_scale,
    stroke_velocity_schedule,
)

__all__ = ["run"]

FS = 250.0  #: logging rate = control rate (Hz)
SCIPY_RTOL = 1e-6
#: simulated seconds of the Radau reference (rtol 1e-9) the accuracy is measured over (2 s with --quick)
ACCURACY_S = 10.0
ACCURACY_CHANNELS = ("v", "pA", "F")


def _train(rig: VirtualRig, quick: bool) -> Any:
    inv = DiscreteInverse.from_reduced(ReducedModel.from_parameters(rig.params))
    tr = pgnn_dataset(rig, PgnnProtocol(strokes=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return train_pgnn(
            recurrent_data(tr, rig.params),
            inv.theta_phy,
            Ts=inv.Ts,
            settings=TrainingSettings(epochs=3 if quick else 10),
        )


def _scenario(rig: VirtualRig, duration: float) -> dict[str, Any]:
    n = round(duration * FS)
    x_limit = 0.15
    v_ref = stroke_velocity_schedule(n / FS, fs=FS, speed=0.04, x0=-x_limit, x_limit=x_limit)
    F_ref = random_ramps((n + 1) / FS, fs=FS, low=1000.0, high=5000.0, seed=2, start=1000.0)
    cfg = rig.configuration()
    x0 = cfg.state(x=-x_limit)
    noise = rig.measurement_noise(n, seed=3)
    return {"n": n, "v_ref": v_ref, "F_ref": F_ref, "x0": x0, "noise": noise}


def _rig_loop(
    rig: VirtualRig,
    fc: ForceController,
    scn: dict[str, Any],
    jit: bool,
    max_step: float,
    repeats: int = 3,
    integrator: Integrator = Integrator.RK4,
    error_control: ErrorControl | None = None,
):
    """The toolkit's closed loop on any rig through its RigLoop (the sensor rate is the rig's)."""
    settings = rig.settings(
        SimulationSettings(fs=FS, jit=jit, max_step=max_step, integrator=integrator, error_control=error_control)
    )
    loop = rig.loop(fc.controller(fs=settings.fs), settings)
    up = round(settings.fs / FS)
    n_periods = scn["n"]
    R = np.vstack([scn["F_ref"][:n_periods], scn["F_ref"][1 : n_periods + 1]])
    W = np.zeros((loop.config.nw, n_periods * loop.period))
    W[loop.config.input_index("v_ref")] = np.repeat(scn["v_ref"], up)
    x0 = scn["x0"] if rig.supply is None else loop.config.state(x=float(scn["x0"][0]))
    c0 = fc.initial_state(float(scn["F_ref"][0]))
    z0 = loop.z0(x0, c0, rig.p())
    N = loop.noise(n_periods * loop.period, 3)
    t0 = time.perf_counter()
    fn = loop.horizon(n_periods)
    Y = evaluate(fn, z0, R, W, rig.p(), N)[1]
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        Y = evaluate(fn, z0, R, W, rig.p(), N)[1]  # as RigLoop.run calls it: zero-copy
        warm.append(time.perf_counter() - t0)
    duration = n_periods / FS
    return {
        "first_s": first,
        "warm_s": min(warm),
        "compile_s": max(first - min(warm), 0.0),
        "realtime_factor": duration / min(warm),
        "F": np.array(Y)[loop.config.output_index("F"), ::up],
    }


def _toolkit(
    rig: VirtualRig, fc: ForceController, scn: dict[str, Any], settings: SimulationSettings, repeats: int = 3
) -> dict[str, Any]:
    cfg = rig.configuration()
    sim = Simulator(cfg, settings)
    ctrl = fc.controller(fs=FS)
    n = scn["n"]
    R = np.vstack([scn["F_ref"][:n], scn["F_ref"][1 : n + 1]])
    W = np.zeros((cfg.nw, n))
    W[cfg.input_index("v_ref")] = scn["v_ref"]
    N = np.zeros((cfg.output.size1_out(0), n))
    for k, v in scn["noise"].items():
        N[cfg.output_index(k)] = v
    z0 = np.concatenate([scn["x0"], fc.initial_state(float(scn["F_ref"][0]))])
    t0 = time.perf_counter()
    fn = sim.closed_loop_horizon(ctrl, n)
    Y = evaluate(fn, z0, R, W, rig.p(), N)[0]
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        Y = evaluate(fn, z0, R, W, rig.p(), N)[0]  # as Simulator.run_closed_loop calls it
        warm.append(time.perf_counter() - t0)
    duration = n / FS
    Y = np.array(Y)
    return {
        "first_s": first,
        "warm_s": min(warm),
        "compile_s": max(first - min(warm), 0.0),
        "realtime_factor": duration / min(warm),
        "F": Y[cfg.output_index("F")],
        "Y_true": {k: Y[cfg.output_index(k)] - N[cfg.output_index(k)] for k in ACCURACY_CHANNELS},
    }


def _radau(rig: VirtualRig, fc: ForceController, scn: dict[str, Any], n: int) -> dict[str, Any]:
    """The ideal-preset loop of :func:`_toolkit` with the plant integrated by Radau (rtol 1e-9, exact
    Jacobian): the same CasADi controller Function, evaluated numerically once per period."""
    cfg = rig.configuration()
    p = rig.p()
    ctrl = fc.controller(fs=FS)
    x_s, w_s = ca.SX.sym("x", cfg.nx), ca.SX.sym("w", cfg.nw)
    f = cfg.rhs(x_s, w_s, p)
    rhs = BufferedFunction(ca.Function("rhs_p", [x_s, w_s], [f], ["x", "w"], ["xdot"]))
    jac = ca.Function("jac_p", [x_s, w_s], [ca.densify(ca.jacobian(f, x_s))], ["x", "w"], ["J"])
    atol = np.array([1e-9 * state_scale(s) for s in cfg.state_names])
    y_idx = [cfg.output_index(k) for k in ctrl.measured]
    u_idx = [cfg.input_index(k) for k in ctrl.commands]
    noise = np.zeros((n, cfg.output.size1_out(0)))
    for k, v in scn["noise"].items():
        noise[:, cfg.output_index(k)] = v[:n]
    x = np.array(scn["x0"], dtype=float)
    c = np.array(fc.initial_state(float(scn["F_ref"][0])), dtype=float)
    w = np.zeros(cfg.nw)
    i_v = cfg.input_index("v_ref")
    Y = np.empty((n, len(ACCURACY_CHANNELS)))
    acc_idx = [cfg.output_index(k) for k in ACCURACY_CHANNELS]
    dt = 1.0 / FS
    t0 = time.perf_counter()
    for k in range(n):
        w[:] = 0.0
        w[i_v] = scn["v_ref"][k]
        y = np.array(cfg.output(x, w, p)).ravel() + noise[k]
        r = np.array([scn["F_ref"][k], scn["F_ref"][k + 1]])
        out = ctrl.function(y[y_idx], r, c)
        u = np.array(out[0]).ravel()
        c = np.array(out[1]).ravel()
        for j, i in enumerate(u_idx):
            w[i] = u[j]
        Y[k] = np.array(cfg.output(x, w, p)).ravel()[acc_idx]
        wk = w.copy()
        sol = solve_ivp(
            lambda _t, xx, wk=wk: rhs(xx, wk),
            (k * dt, (k + 1) * dt),
            x,
            method="Radau",
            rtol=1e-9,
            atol=atol,
            jac=lambda _t, xx, wk=wk: np.array(jac(xx, wk)),
        )
        if sol.status != 0:
            raise RuntimeError(f"Radau failed at period {k}: {sol.message}")
        x = sol.y[:, -1]
    return {"wall_s": time.perf_counter() - t0, "Y": Y}


def _accuracy(tk: dict[str, Any], ref: dict[str, Any]) -> dict[str, float]:
    """Worst error of the toolkit's true outputs over the reference window, % of the reference's range."""
    m = ref["Y"].shape[0]
    out = {}
    for i, k in enumerate(ACCURACY_CHANNELS):
        r = ref["Y"][:, i]
        out[k] = float(np.abs(tk["Y_true"][k][:m] - r).max() / (np.ptp(r) or 1.0) * 100.0)
    return out


def _scipy(rig: VirtualRig, fc: ForceController, model: Any, scn: dict[str, Any], n: int) -> dict[str, Any]:
    cfg = rig.configuration()
    p = rig.p()
    x_s, w_s = ca.SX.sym("x", cfg.nx), ca.SX.sym("w", cfg.nw)
    rhs = BufferedFunction(ca.Function("rhs_p", [x_s, w_s], [cfg.rhs(x_s, w_s, p)], ["x", "w"], ["xdot"]))
    out = BufferedFunction(ca.Function("y_p", [x_s, w_s], [cfg.output(x_s, w_s, p)], ["x", "w"], ["y"]))
    torch_ff = TorchFeedforward(model)
    atol = np.array([1e-6 * state_scale(s) for s in cfg.state_names])
    g = fc.gains
    iF, iv = cfg.output_index("F"), cfg.output_index("v")
    noise = np.zeros((n, cfg.output.size1_out(0)))
    for k, v in scn["noise"].items():
        noise[:, cfg.output_index(k)] = v[:n]
    i_u, i_v = cfg.input_index("u"), cfg.input_index("v_ref")
    A_bar = fc.A_bar
    c0 = fc.initial_state(float(scn["F_ref"][0]))
    integ, hist = float(c0[0]), [float(v) for v in c0[1:]]  # pL[k], pL[k-1], pL[k-2], u_ff[k-1]
    x = np.array(scn["x0"], dtype=float)
    dt = 1.0 / FS
    F_log = np.empty(n)
    nfev = 0
    w = np.zeros(cfg.nw)
    t0 = time.perf_counter()
    for k in range(n):
        w[i_v] = scn["v_ref"][k]
        w[i_u] = 0.0
        y = out(x, w) + noise[k]
        F_log[k] = y[iF]
        pL_next = scn["F_ref"][k + 1] / A_bar
        u_ff = float(torch_ff(np.array([[pL_next, hist[0], hist[1], hist[2], hist[3]]]))[0])
        u_ff = min(max(u_ff, fc.feedforward.u_min), fc.feedforward.u_max)
        hist = [pL_next, hist[0], hist[1], u_ff]
        e = scn["F_ref"][k] - y[iF]
        v = g.kp * e + g.ki * integ + u_ff
        u = min(max(v, g.u_min), g.u_max)
        if not ((v >= g.u_max and e > 0) or (v <= g.u_min and e < 0)):
            integ += g.Ts * e
        w[i_u] = u
        wk = w.copy()
        sol = solve_ivp(
            lambda _t, xx, wk=wk: rhs(xx, wk), (k * dt, (k + 1) * dt), x, method="RK45", rtol=SCIPY_RTOL, atol=atol
        )
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp failed at period {k}: {sol.message}")
        nfev += sol.nfev
        x = sol.y[:, -1]
    wall = time.perf_counter() - t0
    _ = iv
    return {"wall_s": wall, "per_sim_second_s": wall / (n * dt), "nfev": nfev, "F": F_log}


def run(quick: bool) -> dict[str, Any]:
    """Run the toolkit and scipy loops side by side (see the module docstring)."""
    realistic = VirtualRig(paper_parameters())
    rig = VirtualRig.ideal(paper_parameters())  # scipy's Python loop models the ideal preset
    duration = 5.0 if quick else 60.0
    scipy_duration = 2.0 if quick else duration
    t0 = time.perf_counter()
    model = _train(rig, quick)
    train_s = time.perf_counter() - t0
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=model.spec, gains=FORCE_PI_GAINS)
    scn = _scenario(rig, duration)
    settings = SimulationSettings(fs=FS, jit=True)
    n_acc = round(min(duration, 2.0 if quick else ACCURACY_S) * FS)
    radau = _radau(rig, fc, scn, n_acc)
    by_method: dict[str, dict[str, Any]] = {}
    for label, method, ec in INTEGRATORS:
        st = dataclasses.replace(settings, integrator=method, error_control=ec)
        by_method[label] = {
            "ideal": _toolkit(rig, fc, scn, st),
            "real": _rig_loop(realistic, fc, scn, True, st.max_step, integrator=method, error_control=ec),
        }
    tk = by_method[INTEGRATORS[0][0]]["ideal"]
    real = by_method[INTEGRATORS[0][0]]["real"]
    variants = {}
    for step in (2.5e-4, 5e-4):
        v = _rig_loop(realistic, fc, scn, True, step)
        variants[f"max_step_{step:g}_s"] = v["realtime_factor"]
        variants[f"max_step_{step:g}_s_max_dF_N"] = float(np.max(np.abs(v["F"] - real["F"])))
    n_sp = round(scipy_duration * FS)
    sp = _scipy(rig, fc, model, scn, n_sp)
    speedup = sp["per_sim_second_s"] / (tk["warm_s"] / duration)
    by_integrator = {
        m: {
            "realtime_factor": v["real"]["realtime_factor"],
            "realtime_factor_ideal": v["ideal"]["realtime_factor"],
            "speedup_vs_scipy": sp["per_sim_second_s"] / (v["ideal"]["warm_s"] / duration),
            "accuracy_percent_of_range": _accuracy(v["ideal"], radau),
            "compile_s": v["real"]["compile_s"],
        }
        for m, v in by_method.items()
    }
    diff = np.abs(tk["F"][:n_sp] - sp["F"])
    print(f"closed loop, PI + PGNN, {duration:g} s at {FS:g} Hz control (PGNN trained in {train_s:.1f} s, not timed)")
    print(
        f"  toolkit, realistic rig (CasADi JIT, default settings, 1 kHz sensors, I/O chain): compile "
        f"{real['compile_s']:.2f} s, warm run {real['warm_s'] * 1e3:.1f} ms -> {real['realtime_factor']:.0f}x real time"
    )
    print(
        f"  toolkit, ideal preset (CasADi JIT, default settings): compile {tk['compile_s']:.2f} s, warm run "
        f"{tk['warm_s'] * 1e3:.1f} ms -> {tk['realtime_factor']:.0f}x real time"
    )
    for k, v in variants.items():
        if not k.endswith("_N"):
            print(
                f"  toolkit, {k}: {v:.0f}x real time (fixed RK4; max |dF| to the default "
                f"{variants[k + '_max_dF_N']:.2f} N)"
            )
    print(
        f"  scipy solve_ivp RK45 + torch PGNN + Python PI over {scipy_duration:g} s: "
        f"{sp['wall_s']:.2f} s ({sp['per_sim_second_s']:.3f} s per simulated s, {sp['nfev']} rhs evals)"
    )
    print(
        f"  speed-up toolkit vs scipy: {speedup:.0f}x; force traces: max |dF| {diff.max():.3g} N "
        f"(stick-slip: start from rest, stroke reversals), p99 {np.percentile(diff, 99):.3g} N, median "
        f"{np.median(diff):.3g} N, {np.mean(diff <= 1.0) * 100:.1f} % of samples within 1 N"
    )
    for m, v in by_integrator.items():
        acc = ", ".join(f"{k} {x:.3f} %" for k, x in v["accuracy_percent_of_range"].items())
        print(
            f"  {m:17}: {v['realtime_factor']:.0f}x real time (realistic), {v['realtime_factor_ideal']:.0f}x (ideal), "
            f"{v['speedup_vs_scipy']:.0f}x scipy; worst error vs Radau over {n_acc / FS:g} s (ideal preset): {acc}"
        )
    print("  goals: >= 1000x real time, >= 100x scipy (reported, not asserted)")
    return {
        "realtime_factor": real["realtime_factor"],
        "realtime_factor_ideal": tk["realtime_factor"],
        "speedup_vs_scipy": speedup,
        "compile_s": real["compile_s"],
        "toolkit_warm_s": tk["warm_s"],
        "scipy_wall_s": sp["wall_s"],
        "scipy_simulated_s": scipy_duration,
        "scipy_per_sim_second_s": sp["per_sim_second_s"],
        "realtime_factor_variants": variants,
        "accuracy_percent_of_range": by_integrator[INTEGRATORS[0][0]]["accuracy_percent_of_range"],
        "by_integrator": by_integrator,
        "radau_wall_s": radau["wall_s"],
        "agreement_F": {
            "max_abs_N": float(diff.max()),
            "p99_abs_N": float(np.percentile(diff, 99)),
            "median_abs_N": float(np.median(diff)),
            "fraction_within_1_N": float(np.mean(diff <= 1.0)),
        },
        "settings": {
            "duration_s": duration,
            "control_hz": FS,
            "rk4_step_s": settings.max_step,
            "integrator": settings.integrator.value,
            "integrators_compared": [label for label, _, _ in INTEGRATORS],
            "error_control": dataclasses.asdict(ErrorControl()) | {"pair": ErrorControl().pair.value},
            "load_average": list(os.getloadavg()),
            "accuracy": {
                "reference": "ideal preset, same CasADi controller around solve_ivp Radau rtol 1e-9, exact Jacobian",
                "simulated_s": n_acc / FS,
                "channels": list(ACCURACY_CHANNELS),
            },
            "scipy": f"RK45 rtol {SCIPY_RTOL:g}, restarted every period",
            "quick": quick,
            "goals": {"realtime_factor": 1000, "speedup_vs_scipy": 100},
        },
    }
