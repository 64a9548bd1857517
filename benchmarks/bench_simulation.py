"""Simulation speed: the toolkit's simulator against a scipy ``solve_ivp`` implementation of the same.

Two closed-loop scenarios, 60 s each (5 s with ``--quick``), 1 kHz logging, the force PI of
:func:`pgnn_casadi.sim.force_pi_controller` acting every 4 ms:

* ``process``: the cylinder pushing the cast material (Eqs. 11-13). The force set-point repeats a
  4 s cycle: hold 3 kN (the material holds, the piston rests against it), push to 5 kN for 0.2 s (the
  material yields and the piston advances about 6 mm), back to 3 kN.
* ``rig``: the two-cylinder rig; cylinder 2 follows a 40 mm/s velocity set-point reversing at
  +-150 mm (:func:`pgnn_casadi.sim.stroke_velocity_schedule`), cylinder 1's force PI tracks
  random ramps between 1 and 5 kN (:func:`pgnn_casadi.sim.random_ramps`, seed 2).

Toolkit: :class:`pgnn_casadi.sim.Simulator` with ``jit=True`` and the default settings (the error
control over RK4 sub-steps of 0.125 ms, refined three levels deep); the compile time is reported
separately and the real-time factor is taken on the second (warm) run. Scipy: ``solve_ivp`` (RK45,
``rtol = 1e-6``, ``atol`` = 1e-6 of each state's scale) on the same right-hand side, evaluated
numerically through the configuration's CasADi ``rhs`` Function (its low-overhead ``buffer()``
call), restarted every control period (and wherever an exogenous input changes inside one, so the
inputs are held per sample exactly as in the toolkit),
with the PI computed in Python. Both run side by side in one process; the agreement of the two
force traces is reported as a sanity check (max, 99th percentile and median of |F_toolkit -
F_scipy|): they agree to a fraction of a newton except for some 10-100 ms after each stick-slip
transition (break-away from rest, re-sticking), where the discontinuous friction makes the
trajectory sensitive to the integrator and the traces differ by up to a few hundred newtons (the
toolkit at a 4x finer step differs from itself by a similar amount there). With ``--quick`` scipy
runs the first 2.5 s of each scenario (including the first push and the first ramps) and its time is
extrapolated per simulated second (said so in the output and in ``settings``).

Extra keys: ``compile_s``, ``wall_s``, ``agreement_F``, ``realtime_factor_variants`` (each the best of three
warm runs, as the machine may be shared: the default settings, a 0.25 ms RK4 step, the orifice
valve instead of the table) and ``speedup_vs_scipy_plain_call``: the same scipy loop with the ordinary Python call of
the CasADi Functions (DM conversion, ~5-10x slower per call than ``buffer()``) on the first 2.5 s,
extrapolated -- the ratio depends that much on how the baseline evaluates the right-hand side.

Accuracy: ``accuracy_percent_of_range`` ``{scenario: {v, pA, F}}`` is the worst error of the timed
toolkit run against the same loop around scipy's Radau (rtol 1e-9, exact CasADi Jacobian) over the
first ``ACCURACY_S`` seconds, in % of each channel's range there. ``by_integrator`` repeats the timed
run, the scipy ratio and the accuracy for every integrator compared (``rk4_error_control`` is RK4
with the default :class:`~pgnn_casadi.sim.ErrorControl`, whose figures the top-level keys carry;
``rk4_unrefined`` the same with ``refine=0``; ``rk4`` and ``etdrk4`` with fixed sub-steps), in the
same process.

Goals (reported, not asserted): >= 1000x real time, >= 100x faster than scipy.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from collections.abc import Mapping
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from _common import INTEGRATORS, BufferedFunction
from scipy.integrate import solve_ivp

from pgnn_casadi.plant import BAR, LPM, Configuration, ParameterSet, Process, Rig, ValveCharacteristic, paper_parameters
from pgnn_casadi.sim import (
    FORCE_PI_GAINS,
    ErrorControl,
    SimulationSettings,
    Simulator,
    force_pi_controller,
    random_ramps,
    state_scale,
    stroke_velocity_schedule,
)

__all__ = ["run"]

FS = 1000.0  #: logging rate (Hz)
SCIPY_METHOD = "RK45"
SCIPY_RTOL = 1e-6
#: simulated seconds of the second scipy variant (plain Function calls), extrapolated
PLAIN_CALL_S = 2.5
#: simulated seconds of the Radau reference (rtol 1e-9) the accuracy is measured over
ACCURACY_S = 2.5
#: channels whose accuracy is reported
ACCURACY_CHANNELS = ("v", "pA", "F")


class Scenario(NamedTuple):
    """One closed-loop benchmark case (a NamedTuple: ``benchmarks/run.py`` loads this file without
    registering it in ``sys.modules``, which frozen dataclasses need)."""

    name: str
    config: Configuration
    x0: np.ndarray
    F_ref: np.ndarray  # per control period (N)
    exogenous: Mapping[str, np.ndarray]  # input name -> per output sample (SI)
    description: str


def _process_scenario(params: ParameterSet, duration: float, period: int) -> Scenario:
    n_periods = round(duration * FS / period)
    t = np.arange(n_periods) * period / FS
    corners = ((0.0, 3000.0), (1.5, 3000.0), (1.8, 5000.0), (2.0, 5000.0), (2.3, 3000.0), (4.0, 3000.0))
    ts, fs_ = zip(*corners, strict=True)
    F_ref = np.minimum(np.interp(t % 4.0, ts, fs_), 3000.0 * t / 0.5)  # ramp up from 0 first
    cfg = Process(params)
    return Scenario(
        "process",
        cfg,
        cfg.default_state(),
        F_ref,
        {},
        "force PI, 4 s cycles 3 kN -> 5 kN (0.2 s) -> 3 kN against the material",
    )


def _rig_scenario(params: ParameterSet, duration: float, period: int) -> Scenario:
    n_periods = round(duration * FS / period)
    x_limit = 0.15
    cfg = Rig(params)
    v_ref = stroke_velocity_schedule(n_periods * period / FS, fs=FS, speed=0.04, x0=-x_limit, x_limit=x_limit)
    F_ref = random_ramps(n_periods * period / FS, fs=FS / period, low=1000.0, high=5000.0, seed=2, start=1000.0)
    return Scenario(
        "rig",
        cfg,
        cfg.state(x=-x_limit),
        F_ref,
        {"v_ref": v_ref},
        "cylinder 2 at 40 mm/s reversing at +-150 mm, cylinder 1 force PI on random ramps 1-5 kN",
    )


# ---------------------------------------------------------------------------------- toolkit
def _toolkit(scn: Scenario, settings: SimulationSettings, *, warm_runs: int = 3) -> dict[str, Any]:
    sim = Simulator(scn.config, settings)
    ctrl = force_pi_controller(fs=FS)
    kwargs = {"exogenous": dict(scn.exogenous) or None, "x0": scn.x0}
    t0 = time.perf_counter()
    sim.run_closed_loop(ctrl, scn.F_ref[:, None], **kwargs)  # builds, JIT-compiles and runs
    first = time.perf_counter() - t0
    warm = []
    for _ in range(warm_runs):  # the first of these is the second run, the reported one
        t0 = time.perf_counter()
        tr = sim.run_closed_loop(ctrl, scn.F_ref[:, None], **kwargs)
        warm.append(time.perf_counter() - t0)
    duration = len(tr) / FS
    return {
        "first_s": first,
        "warm_s": warm[0],
        "compile_s": max(first - warm[0], 0.0),
        "realtime_factor": duration / warm[0],
        "realtime_factor_best": duration / min(warm),
        "F": np.asarray(tr["F_N"]),
        "Y": {k: tr.si(k) for k in ACCURACY_CHANNELS},
        "x_mm": (float(tr["x_mm"].min()), float(tr["x_mm"].max())),
    }


# ---------------------------------------------------------------------------------- scipy
def _scipy(
    scn: Scenario,
    n_periods: int,
    period: int,
    *,
    plain_call: bool = False,
    method: str = SCIPY_METHOD,
    rtol: float = SCIPY_RTOL,
) -> dict[str, Any]:
    """The loop around ``solve_ivp``; ``method="Radau"`` passes the exact CasADi Jacobian."""
    cfg = scn.config
    p = cfg.p_nominal()
    x_s = ca.SX.sym("x", cfg.nx)
    w_s = ca.SX.sym("w", cfg.nw)
    rhs_fn = ca.Function("rhs_p", [x_s, w_s], [cfg.rhs(x_s, w_s, p)], ["x", "w"], ["xdot"])
    jac_fn = ca.Function("jac_p", [x_s, w_s], [ca.densify(ca.jacobian(cfg.rhs(x_s, w_s, p), x_s))], ["x", "w"], ["J"])
    i_F = cfg.output_index("F")
    force_fn = ca.Function("force", [x_s, w_s], [cfg.output(x_s, w_s, p)[i_F]], ["x", "w"], ["F"])
    i_acc = [cfg.output_index(k) for k in ACCURACY_CHANNELS]
    acc_fn = ca.Function("y_acc", [x_s, w_s], [cfg.output(x_s, w_s, p)[i_acc]], ["x", "w"], ["y"])
    if plain_call:  # the ordinary Python call of a CasADi Function (DM in, DM out)

        def rhs(x: np.ndarray, w: np.ndarray) -> np.ndarray:
            return np.asarray(rhs_fn(x, w)).ravel()

        def force(x: np.ndarray, w: np.ndarray) -> np.ndarray:
            return np.asarray(force_fn(x, w)).ravel()
    else:
        rhs = BufferedFunction(rhs_fn)
        force = BufferedFunction(force_fn)
    atol = np.array([1e-6 * state_scale(s) for s in cfg.state_names])
    g = FORCE_PI_GAINS
    n = n_periods * period
    W = np.zeros((n, cfg.nw))
    for k, v in scn.exogenous.items():
        W[:, cfg.input_index(k)] = v[:n]
    i_u = cfg.input_index("u")
    dt = 1.0 / FS
    x = np.array(scn.x0, dtype=float)
    integ = 0.0
    F_log = np.empty(n)
    Y_log = np.empty((n, len(ACCURACY_CHANNELS)))
    nfev = 0
    implicit = method in ("Radau", "BDF", "LSODA")
    t0 = time.perf_counter()
    for k in range(n_periods):
        j0 = k * period
        F_meas = float(force(x, W[j0])[0])
        e = scn.F_ref[k] - F_meas
        v = g.kp * e + g.ki * integ
        u = min(max(v, g.u_min), g.u_max)
        if not ((v >= g.u_max and e > 0) or (v <= g.u_min and e < 0)):
            integ += g.Ts * e
        Wk = W[j0 : j0 + period].copy()
        Wk[:, i_u] = u
        # runs of samples with identical inputs: one solve_ivp each, outputs at every sample
        starts = [0] + [j for j in range(1, period) if np.any(Wk[j] != Wk[j - 1])] + [period]
        for a, b in itertools.pairwise(starts):
            wk = Wk[a]
            ta, tb = (j0 + a) * dt, (j0 + b) * dt
            extra = {"jac": lambda _t, y, wk=wk: np.array(jac_fn(y, wk))} if implicit else {}
            sol = solve_ivp(
                lambda _t, y, wk=wk: rhs(y, wk),
                (ta, tb),
                x,
                method=method,
                rtol=rtol,
                atol=atol * 1e-3 if implicit else atol,
                t_eval=(j0 + np.arange(a, b + 1)) * dt,
                **extra,
            )
            if sol.status != 0:
                raise RuntimeError(f"solve_ivp failed in the {scn.name} scenario: {sol.message}")
            nfev += sol.nfev
            for j in range(a, b):
                F_log[j0 + j] = force(sol.y[:, j - a], Wk[j])[0]
                if implicit:
                    Y_log[j0 + j] = np.array(acc_fn(sol.y[:, j - a], Wk[j])).ravel()
            x = sol.y[:, -1]
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "per_sim_second_s": wall / (n * dt), "nfev": nfev, "F": F_log, "Y": Y_log}


def _accuracy(tk: dict[str, Any], ref: dict[str, Any]) -> dict[str, float]:
    """Worst error of the toolkit's channels over the reference window, % of the reference's range."""
    m = ref["Y"].shape[0]
    out = {}
    for i, k in enumerate(ACCURACY_CHANNELS):
        r = ref["Y"][:, i]
        out[k] = float(np.abs(tk["Y"][k][:m] - r).max() / (np.ptp(r) or 1.0) * 100.0)
    return out


# ---------------------------------------------------------------------------------- driver
def run(quick: bool) -> dict[str, Any]:
    """Run both scenarios side by side; return the result dict (see module docstring)."""
    params = paper_parameters()
    duration = 5.0 if quick else 60.0
    scipy_duration = 2.5 if quick else duration  # quick: includes the first push / first ramps
    period = round(FORCE_PI_GAINS.Ts * FS)
    settings = SimulationSettings(fs=FS, jit=True)
    coarse = dataclasses.replace(settings, max_step=2.5e-4, error_control=None)  # fixed RK4 at 0.25 ms
    orifice = params.replace(valve=ValveCharacteristic.orifice(Q_nom=40 * LPM, dp_nom=35 * BAR))

    result: dict[str, Any] = {
        "realtime_factor": {},
        "speedup_vs_scipy": {},
        "compile_s": {},
        "wall_s": {},
        "scipy_per_sim_second_s": {},
        "agreement_F": {},
        "realtime_factor_variants": {},
    }
    rows = []
    for make in (_process_scenario, _rig_scenario):
        scn = make(params, duration, period)
        n_sp = round(scipy_duration * FS / period)
        sp = _scipy(scn, n_sp, period)
        radau = _scipy(scn, round(min(duration, ACCURACY_S) * FS / period), period, method="Radau", rtol=1e-9)
        per_method = {}
        for label, method, ec in INTEGRATORS:
            run_m = _toolkit(scn, dataclasses.replace(settings, integrator=method, error_control=ec))
            per_method[label] = {
                "realtime_factor": run_m["realtime_factor"],
                "realtime_factor_best": run_m["realtime_factor_best"],
                "speedup_vs_scipy": sp["per_sim_second_s"] / (run_m["warm_s"] / duration),
                "accuracy_percent_of_range": _accuracy(run_m, radau),
                "compile_s": run_m["compile_s"],
                "_run": run_m,
            }
        tk = per_method[INTEGRATORS[0][0]].pop("_run")
        for v in per_method.values():
            v.pop("_run", None)
        result.setdefault("by_integrator", {})[scn.name] = per_method
        result.setdefault("accuracy_percent_of_range", {})[scn.name] = per_method[INTEGRATORS[0][0]][
            "accuracy_percent_of_range"
        ]
        result.setdefault("radau_wall_s", {})[scn.name] = radau["wall_s"]
        toolkit_per_second = tk["warm_s"] / duration
        speedup = sp["per_sim_second_s"] / toolkit_per_second
        m = n_sp * period
        diff = np.abs(tk["F"][:m] - sp["F"])
        p99 = float(np.percentile(diff, 99))
        F_range = float(np.ptp(sp["F"])) or 1.0
        result["realtime_factor"][scn.name] = tk["realtime_factor"]
        result["speedup_vs_scipy"][scn.name] = speedup
        result["compile_s"][scn.name] = tk["compile_s"]
        result["wall_s"][scn.name] = {
            "toolkit_warm": tk["warm_s"],
            "toolkit_first": tk["first_s"],
            "scipy": sp["wall_s"],
        }
        result["scipy_per_sim_second_s"][scn.name] = sp["per_sim_second_s"]
        result["agreement_F"][scn.name] = {
            "max_abs_N": float(diff.max()),
            "max_rel_to_range": float(diff.max() / F_range),
            "p99_abs_N": p99,
            "median_abs_N": float(np.median(diff)),
            "over_s": m / FS,
        }
        variants = {
            "best_of_3_warm_runs": tk["realtime_factor_best"],
            "coarse_step_2.5e-4_s": _toolkit(scn, coarse)["realtime_factor_best"],
        }
        if scn.name == "process":
            variants["orifice_valve"] = _toolkit(scn._replace(config=Process(orifice)), settings)[
                "realtime_factor_best"
            ]
        result["realtime_factor_variants"][scn.name] = variants
        n_plain = round(min(duration, PLAIN_CALL_S) * FS / period)
        plain = _scipy(scn, n_plain, period, plain_call=True)
        result.setdefault("speedup_vs_scipy_plain_call", {})[scn.name] = plain["per_sim_second_s"] / toolkit_per_second
        rows.append(
            (
                scn.name,
                tk["compile_s"],
                tk["warm_s"],
                tk["realtime_factor"],
                sp["wall_s"],
                scipy_duration,
                sp["per_sim_second_s"],
                speedup,
                diff.max(),
                p99,
                sp["nfev"],
            )
        )
        result.setdefault("scenarios", {})[scn.name] = {"description": scn.description, "x_range_mm": tk["x_mm"]}
    result["settings"] = {
        "duration_s": duration,
        "fs_hz": FS,
        "control_period_s": period / FS,
        "max_step_s": settings.max_step,
        "rk4_substeps": settings.substeps,
        "integrator": settings.integrator.value,
        "integrators_compared": [label for label, _, _ in INTEGRATORS],
        "error_control": dataclasses.asdict(ErrorControl()) | {"pair": ErrorControl().pair.value},
        "load_average": list(os.getloadavg()),
        "accuracy": {
            "reference": "same loop around solve_ivp Radau, rtol 1e-9, atol 1e-9 x state scale, exact Jacobian",
            "simulated_s": min(duration, ACCURACY_S),
            "channels": list(ACCURACY_CHANNELS),
        },
        "jit": True,
        "valve": params.valve.describe(),
        "scipy": {
            "method": SCIPY_METHOD,
            "rtol": SCIPY_RTOL,
            "atol": "1e-6 x state scale",
            "rhs": "CasADi rhs Function via buffer()",
            "restart": "every control period",
            "plain_call_variant_simulated_s": min(duration, PLAIN_CALL_S),
            "simulated_s": scipy_duration,
            "extrapolated": scipy_duration < duration,
        },
        "quick": quick,
    }
    print(
        f"simulation benchmark: {duration:g} s simulated, 1 kHz log, PI every {period / FS * 1e3:g} ms"
        + (f"; scipy on {scipy_duration:g} s, extrapolated per simulated second" if quick else "")
    )
    print(
        f"{'config':8} {'compile':>8} {'toolkit':>9} {'x real':>8} {'scipy':>8} {'over':>6} "
        f"{'scipy/s':>8} {'speedup':>8} {'|dF|max':>8} {'|dF|p99':>9} {'nfev':>8}"
    )
    for r in rows:
        print(
            f"{r[0]:8} {r[1]:7.2f}s {r[2] * 1e3:7.1f}ms {r[3]:8.0f} {r[4]:7.2f}s {r[5]:5.1f}s "
            f"{r[6]:7.3f}s {r[7]:8.1f} {r[8]:7.2f}N {r[9]:8.3f}N {r[10]:8d}"
        )
    for name, per in result["by_integrator"].items():
        for m, v in per.items():
            acc = ", ".join(f"{k} {x:.3f} %" for k, x in v["accuracy_percent_of_range"].items())
            print(
                f"{name:8} {m:17}: {v['realtime_factor']:.0f}x real time (best {v['realtime_factor_best']:.0f}x), "
                f"{v['speedup_vs_scipy']:.1f}x scipy, worst error vs Radau over {min(duration, ACCURACY_S):g} s: {acc}"
            )
    for name, v in result["realtime_factor_variants"].items():
        print(
            f"variants {name}: "
            + ", ".join(f"{k} {x:.0f}x real time" for k, x in v.items())
            + f"; vs scipy with plain Function calls ({PLAIN_CALL_S:g} s, extrapolated): "
            f"{result['speedup_vs_scipy_plain_call'][name]:.0f}x"
        )
    return result
