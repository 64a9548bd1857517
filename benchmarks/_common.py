"""Helpers shared by the benchmarks (imported by ``bench_*.py``; ``run.py`` puts this folder on the path)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from pgnn_casadi.sim import ErrorControl, Integrator

__all__ = ["INTEGRATORS", "BufferedFunction"]

#: Integrators timed side by side by the simulation benchmarks: ``(label, integrator, error
#: control)``; the first is the default SimulationSettings and gives the top-level figures.
INTEGRATORS = (
    # the default SimulationSettings: the error control refined three levels below the 0.125 ms
    # sub-steps (15.6 us, 1.95 us, 0.24 us)
    ("rk4_error_control", Integrator.RK4, ErrorControl()),
    # the error control without refinement (the default before 2026-12-16): fixed sub-steps where rejected
    ("rk4_unrefined", Integrator.RK4, ErrorControl(refine=0)),
    ("rk4", Integrator.RK4, None),  # fixed sub-steps only
    ("etdrk4", Integrator.ETDRK4, None),
)


class BufferedFunction:
    """Numeric evaluation of a CasADi Function through its low-overhead buffer interface.

    The scipy baselines call the right-hand side hundreds of thousands of times; ``Function.buffer()``
    avoids the per-call DM conversion, so the comparison measures the integrators, not the glue.
    """

    def __init__(self, fn: ca.Function) -> None:
        self._buf, self._trigger = fn.buffer()
        self._args = [np.zeros(fn.size1_in(i)) for i in range(fn.n_in())]
        self._res = np.zeros(fn.size1_out(0))
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._res))

    def __call__(self, *args: np.ndarray) -> np.ndarray:
        for dst, src in zip(self._args, args, strict=True):
            dst[:] = src
        self._trigger()
        return self._res.copy()
