"""Identification speed: the toolkit vs scipy ``least_squares`` with finite-difference Jacobians.

Both solve the same problem, side by side in one run: the virtual-rig campaign (valve steps and
the blocked-piston test) with the same scaled unknowns, bounds, start point and noise-weighted
residuals, simulated by the same RK4 discretisation.

* toolkit: :func:`pgnn_casadi.identify.identify` (exact AD sensitivities, Levenberg-Marquardt,
  compiled Functions from the on-disk cache; the one-time compilation is timed separately), with
  its default threads (every CPU: independent experiments are simulated at once) and again on one
  thread (``speedup_vs_scipy_one_thread``; the same numbers bit for bit);
* scipy: ``least_squares(method="trf", jac="2-point")`` on a residual function that simulates
  every experiment with the toolkit's :class:`~pgnn_casadi.sim.Simulator` (``horizon``,
  default settings, as a user would call it), tolerances tight enough to reach the same minimum.

Headline problem: ``sigma``, ``F_c0``, ``C_i`` and the initial pressures of every experiment (the
cost is smooth enough in these that both methods reach the same minimum). The second comparison is
the campaign job itself, which also fits the Stribeck pair ``F_s0``, ``c_s``: the stick band makes
the cost piecewise smooth in them, with shallow local minima along their correlation valley, so
the two methods may stop in different ones (reported, not part of the headline). Timing goals are
reported, never asserted. Last stdout line: ``{"speedup_vs_scipy", "cost_rel_diff", "seconds":
{"toolkit", "scipy"}}`` plus details (``threads``, ``speedup_vs_scipy_one_thread``,
``seconds.toolkit_one_thread``).

The timed toolkit fit is the fit with its interval checks, without the valve table check
(``[solver] table_check``, on by default: a refit from the estimates with the table's other
interpolant that widens the intervals; scipy's fit has nothing like it). That run is timed too:
``seconds.toolkit_with_table_check`` and ``speedup_vs_scipy_with_table_check`` (the same estimates
and cost, ``table_check_same_cost``).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from pgnn_casadi.identify import PAPER_RIG_CAMPAIGN, Problem, make_identification_campaign
from pgnn_casadi.identify._fit import IdentificationJob, identify, load_job, table_check_job
from pgnn_casadi.identify._problem import HOLD, available_cpus
from pgnn_casadi.plant import MODEL_PARAMETERS, ModelOptions
from pgnn_casadi.sim import SimulationSettings, Simulator


def _fitted_outputs(d, Y_all: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A window's fitted rows from all simulated outputs; a still window's hold penalty (``HOLD``) as
    the toolkit defines it: the actuator force beyond the model's static friction, fitted to 0."""
    q = dict(zip(MODEL_PARAMETERS, p, strict=True))
    vs = ModelOptions().v_stick
    rows = []
    for i in d.out_idx:
        if i == HOLD:
            F_static = q["sigma"] * vs + q["F_c0"] + q["F_s0"] * np.exp(-vs / q["c_s"])
            rows.append(np.maximum(np.abs(Y_all[d.config.output_index("F")]) - F_static, 0.0))
        else:
            rows.append(Y_all[i])
    return np.vstack(rows)


def _scipy_fit(job: IdentificationJob) -> tuple[float, float, int]:
    """scipy least_squares with 2-point finite differences; returns (cost, seconds, nfev)."""
    problem = Problem(job, jit=False, max_step=job.options.max_step)  # layout, data, scaling only
    sims = []
    for d in problem.data:
        # the fitted model's own fixed sub-steps (the identification does not use the error control)
        settings = SimulationSettings(fs=float(d.experiment.fs), max_step=job.options.max_step, error_control=None)
        sim = Simulator(d.config, settings)
        sims.append(sim.horizon(d.Y.shape[1]))

    def residual(z: np.ndarray) -> np.ndarray:
        p = problem.parameters(z)
        out = []
        for d, h in zip(problem.data, sims, strict=True):
            _, Y, _ = h(problem.initial_state(d, z), d.W, p)
            Y = _fitted_outputs(d, np.array(Y), p)
            r = (Y - d.Y) / d.sigma[:, None]
            out.append((r if d.weight is None else r * d.weight).ravel())
        return np.concatenate(out)

    z0 = problem.z0()
    lo, hi = problem.bounds()
    t0 = time.perf_counter()
    sol = least_squares(
        residual, z0, bounds=(lo, hi), jac="2-point", method="trf", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=20000
    )
    return float(sol.cost), time.perf_counter() - t0, int(sol.nfev + sol.njev * z0.size)


def _toolkit_fit(
    job: IdentificationJob, threads: int | None = None, *, table_check: bool = False
) -> tuple[float, float, float, int]:
    """identify(); returns (cost, fit seconds, compile/load seconds, iterations).

    ``table_check``: also the refit with the valve table's other interpolant (its model compiled
    beforehand too), which widens the intervals and has no counterpart in the scipy fit."""
    t0 = time.perf_counter()
    Problem(job, jit=True, max_step=job.options.max_step).functions_ready()
    if table_check:
        Problem(table_check_job(job), jit=True, max_step=job.options.max_step).functions_ready()
    t_compile = time.perf_counter() - t0
    opts = dataclasses.replace(job.options, jit=True, tolerance=1e-12, threads=threads, table_check=table_check)
    res = identify(job, options=opts)
    return res.cost, res.seconds, t_compile, res.iterations


def _compare(job: IdentificationJob, label: str) -> dict:
    cost_t, sec_t, sec_c, iters = _toolkit_fit(job)
    print(
        f"[{label}] toolkit: cost {cost_t:.12g} in {sec_t:.2f} s ({iters} iterations, "
        f"{available_cpus()} threads; compile or cache load before: {sec_c:.1f} s)",
        flush=True,
    )
    cost_1, sec_1, _, _ = _toolkit_fit(job, threads=1)
    print(f"[{label}] toolkit: cost {cost_1:.12g} in {sec_1:.2f} s on one thread", flush=True)
    cost_c, sec_tc, _, _ = _toolkit_fit(job, table_check=True)
    print(f"[{label}] toolkit: cost {cost_c:.12g} in {sec_tc:.2f} s with the table check", flush=True)
    cost_s, sec_s, nsim = _scipy_fit(job)
    print(f"[{label}] scipy  : cost {cost_s:.12g} in {sec_s:.2f} s (~{nsim} residual evaluations)", flush=True)
    rel = abs(cost_t - cost_s) / max(abs(cost_s), 1e-300)
    return {
        "speedup_vs_scipy": sec_s / sec_t,
        "speedup_vs_scipy_one_thread": sec_s / sec_1,
        "speedup_vs_scipy_with_table_check": sec_s / sec_tc,
        "table_check_same_cost": cost_c == cost_t,
        "threads": available_cpus(),
        "one_thread_same_cost": cost_1 == cost_t,
        "cost_rel_diff": rel,
        "seconds": {"toolkit": sec_t, "scipy": sec_s, "toolkit_one_thread": sec_1, "toolkit_with_table_check": sec_tc},
        "compile_seconds": sec_c,
        "toolkit_below_scipy": cost_t <= cost_s,
    }


def run(quick: bool) -> dict:
    """Run both comparisons; ``quick`` uses the quick campaign (4 steps of 0.6 s)."""
    with tempfile.TemporaryDirectory(prefix="pgnn_bench_id_") as tmp:
        # the committed campaign's rig (ideal preset, 60 Hz spool, white noise): since the virtual rig
        # of issue 14 the default is the realistic preset, a different (far harder) problem
        job_path = make_identification_campaign(Path(tmp) / "campaign", seed=7, quick=quick, rig=PAPER_RIG_CAMPAIGN)
        job = load_job(job_path)
        smooth = IdentificationJob.build(
            job.params,
            ("sigma", "F_c0", "C_i"),
            job.experiments,
            initial={n: job.initial[n] for n in ("sigma", "F_c0", "C_i")},
            spool=job.spool,
            options=job.options,
        )
        main = _compare(smooth, "sigma, F_c0, C_i + initial pressures")
        full = _compare(job, "campaign job: + F_s0, c_s")
    print(
        f"speedup {main['speedup_vs_scipy']:.1f}x (goal >= 20x; one thread "
        f"{main['speedup_vs_scipy_one_thread']:.1f}x), final costs agree to "
        f"{main['cost_rel_diff']:.2e} relative (goal 1e-6); with the Stribeck pair: "
        f"{full['speedup_vs_scipy']:.1f}x (one thread {full['speedup_vs_scipy_one_thread']:.1f}x), "
        f"costs differ by {full['cost_rel_diff']:.2e} "
        f"(lower: {'toolkit' if full['toolkit_below_scipy'] else 'scipy'}); with the valve table check "
        f"{main['speedup_vs_scipy_with_table_check']:.1f}x and {full['speedup_vs_scipy_with_table_check']:.1f}x"
    )
    out = dict(main)
    out["campaign_job"] = full
    return out
