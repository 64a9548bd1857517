"""One output sample of a :class:`~pgnn_casadi.sim.Simulator`, written out in Python.

The graph of ``Simulator.horizon`` and the closed loops decides per sample in CasADi conditionals;
here the same decisions are taken in Python, one Function call at a time, so a test can compare
the composed graph with the rules the simulation guide states:

* the error control's coarse step where its estimate is within the tolerance (``<= 1``);
* else ``substeps`` fixed sub-steps; with ``ErrorControl.refine = L`` each sub-step is first one
  step of the pair, kept where its estimate allows, else split into ``REFINE_FACTOR`` steps
  checked the same way, down to ``L`` levels, the last level unchecked steps of the integrator.
"""

from __future__ import annotations

import numpy as np

from pgnn_casadi.sim import Simulator
from pgnn_casadi.sim._simulator import REFINE_FACTOR


def _vec(a: object) -> np.ndarray:
    return np.array(a, dtype=float).ravel()


def _substep(sim: Simulator, x: np.ndarray, w: np.ndarray, p: np.ndarray, h: float, level: int) -> np.ndarray:
    ec = sim.settings.error_control
    levels = 0 if ec is None else ec.refine
    if levels == 0:
        return _vec(sim.substep(x, w, p))
    if level > levels:
        return _vec(sim._fixed_step(h)(x, w, p))
    x_c, err = sim._pair_step(h, 1)(x, w, p)
    if float(err) <= 1.0:
        return _vec(x_c)
    for _ in range(REFINE_FACTOR):
        x = _substep(sim, x, w, p, h / REFINE_FACTOR, level + 1)
    return x


def sample_by_hand(sim: Simulator, x: np.ndarray, w: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The state after one output sample from ``x`` with the inputs ``w`` held."""
    if sim.settings.error_control is not None:
        x_c, err = sim.coarse_step(x, w, p)
        if float(err) <= 1.0:
            return _vec(x_c)
    h = sim.settings.dt / sim.settings.substeps
    x = _vec(x)
    for _ in range(sim.settings.substeps):
        x = _substep(sim, x, w, p, h, 1)
    return x
