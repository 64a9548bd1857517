"""Monte Carlo throughput: many perturbed rigs in one CasADi ``map``, one thread against two.

Scenario: the closed loop of the Monte Carlo study (:func:`pgnn_casadi.closed_loop.monte_carlo`) on
the realistic rig (1 kHz sensors, I/O chain, discrete velocity loop): the force PI without
feedforward (the feedforward's cost is not what is measured) on a
:class:`~pgnn_casadi.closed_loop.RandomForceRamps` profile of ``DURATION`` s (2 s with ``--quick``),
``n`` plants drawn with the study's :class:`~pgnn_casadi.closed_loop.Perturbation` (seed 0). The
loop's horizon is JIT-compiled once per integrator; ``horizon.map(n, "thread", w)`` is timed warm,
best of 3, for ``w = 1`` and ``w = 2``, the two interleaved.

Keys: ``plants_per_s`` (two threads, the default integrator), ``parallel_efficiency``
(``t_1 / (2 t_2)``), ``realtime_factor_all_plants`` and ``by_integrator`` with the same for ``rk4``
``etdrk4``, ``rk4_error_control`` (RK4 with the default :class:`~pgnn_casadi.sim.ErrorControl`)
and ``rk4_unrefined`` (its ``refine=0``).
The maps are checked to return the same trajectories with one and two threads.
Goal (reported, not asserted): parallel efficiency >= 0.8 with two threads; on a machine shared with
other jobs the second core is not free, and the figure says so.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import numpy as np
from _common import INTEGRATORS

from pgnn_casadi.closed_loop import ForceController, MapParallelization, Perturbation, RandomForceRamps
from pgnn_casadi.plant import MODEL_PARAMETERS, paper_parameters
from pgnn_casadi.sim import FORCE_PI_GAINS, ErrorControl, Integrator, SimulationSettings, VirtualRig, evaluate

__all__ = ["run"]

DURATION = 6.0


def _time(fn: Any, args: tuple, repeats: int = 3) -> tuple[float, np.ndarray]:
    best, Y = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        Y = evaluate(fn, *args)[1]
        best = min(best, time.perf_counter() - t0)
    return best, np.array(Y)


def _case(
    rig: VirtualRig, n: int, duration: float, integrator: Integrator, error_control: ErrorControl | None
) -> dict[str, Any]:
    gains = FORCE_PI_GAINS
    settings = rig.settings(
        SimulationSettings(fs=1.0 / gains.Ts, jit=True, integrator=integrator, error_control=error_control)
    )
    fc = ForceController(A_bar=rig.params.A_bar, feedforward=None, gains=gains)
    loop = rig.loop(fc.controller(fs=settings.fs), settings)
    prof = dataclasses.replace(RandomForceRamps(), duration=duration).profile(
        rig.params.stroke, fs=settings.fs, period=loop.period
    )
    R = prof.reference().T
    W = np.zeros((loop.config.nw, prof.n))
    W[loop.config.input_index("v_ref")] = prof.v_ref[: prof.n]
    p0 = rig.p()
    F0 = float(prof.F_ref[0])
    ps = rig.params
    pA = min(max((F0 + 10e5 * ps.A_B) / ps.A_A, ps.p_T), ps.p_S)
    x0 = loop.config.state(x=prof.x0, pA=pA, pB=10e5, pA2=pA, pB2=10e5)
    z0 = loop.z0(x0, fc.initial_state(F0), p0)
    N = loop.noise(prof.n, 5)
    P = np.tile(p0[:, None], (1, n))
    for k, f in Perturbation().factors(n, seed=0).items():
        P[MODEL_PARAMETERS.index(k)] *= f
    t0 = time.perf_counter()
    fn = loop.horizon(prof.n_periods)
    fn(z0, R, W, p0, N)
    compile_s = time.perf_counter() - t0
    maps = {w: fn.map(n, MapParallelization.THREAD.value, w) for w in (1, 2)}
    for m in maps.values():
        m(z0, R, W, P, N)  # first call: thread pools, buffers
    times: dict[int, float] = {1: np.inf, 2: np.inf}
    outs: dict[int, np.ndarray] = {}
    for _ in range(3):  # interleaved, so both see the same load
        for w, m in maps.items():
            t, Y = _time(m, (z0, R, W, P, N), repeats=1)
            times[w] = min(times[w], t)
            outs[w] = Y
    same = bool(np.array_equal(outs[1], outs[2], equal_nan=True))
    return {
        "plants_per_s": n / times[2],
        "plants_per_s_1_thread": n / times[1],
        "parallel_efficiency": times[1] / (2.0 * times[2]),
        "realtime_factor_all_plants": n * prof.n_periods * loop.period / settings.fs / times[2],
        "wall_s": {"1_thread": times[1], "2_threads": times[2]},
        "compile_s": compile_s,
        "threads_agree_bit_for_bit": same,
        "simulated_s_per_plant": prof.n / settings.fs,
    }


def run(quick: bool) -> dict[str, Any]:
    """Time the mapped Monte Carlo loop with one and two threads (see the module docstring)."""
    rig = VirtualRig(paper_parameters())
    n = 8 if quick else 32
    duration = 2.0 if quick else DURATION
    load = os.getloadavg()
    by = {label: _case(rig, n, duration, m, ec) for label, m, ec in INTEGRATORS}
    load_after = os.getloadavg()
    print(f"Monte Carlo: {n} perturbed realistic rigs x {duration:g} s, force PI, one CasADi map (JIT)")
    for m, v in by.items():
        print(
            f"  {m:17}: {v['plants_per_s']:.2f} plants/s with 2 threads ({v['plants_per_s_1_thread']:.2f} with 1), "
            f"parallel efficiency {v['parallel_efficiency']:.2f}, {v['realtime_factor_all_plants']:.0f}x real time "
            f"in all, threads agree bit for bit: {v['threads_agree_bit_for_bit']}"
        )
    print(f"  load average before / after: {load[0]:.1f} / {load_after[0]:.1f} on {os.cpu_count()} cores")
    print("  goal: parallel efficiency >= 0.8 with two threads (reported, not asserted)")
    first = by[INTEGRATORS[0][0]]
    return {
        "plants_per_s": first["plants_per_s"],
        "parallel_efficiency": first["parallel_efficiency"],
        "realtime_factor_all_plants": first["realtime_factor_all_plants"],
        "by_integrator": by,
        "settings": {
            "plants": n,
            "duration_s": duration,
            "rig": "realistic",
            "controller": "force PI, no feedforward",
            "map": "thread, 1 and 2 workers, best of 3 interleaved",
            "integrator": INTEGRATORS[0][0],
            "load_average_before_after": [load[0], load_after[0]],
            "cpu_count": os.cpu_count(),
            "quick": quick,
            "goals": {"parallel_efficiency": 0.8},
        },
    }
