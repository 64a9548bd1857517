"""Figures of the mill's entrance cycle: the Fig. 7 analogue (force exchange between the two cylinders).

Every function takes finished result values of :mod:`pgnn_casadi.closed_loop` and a path, writes
one small PNG and returns the path.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..closed_loop import MillRun
from ._figure import save_figure

__all__ = ["plot_mill_cycle", "plot_mill_handover"]


def _two_cycles(run: MillRun, first: int) -> slice:
    t = run.signals["t_s"]
    c = run.cycles
    a = c[first - 1].t_swap_s - 0.5 if first > 1 else t[0]
    last = c[min(first + 1, len(c)) - 1].t_swap_s + 1.0
    return slice(int(np.searchsorted(t, a)), int(np.searchsorted(t, last)))


def plot_mill_cycle(runs: Sequence[MillRun], path: str | os.PathLike[str], *, first: int = 2) -> Path:
    """Fig. 7 analogue: both cylinders' forces and the resultant over two cycles, one panel per controller.

    ``first``: the first of the two cycles shown (the default skips the start-up of cycle 1). The
    bottom panel is the billet's speed of every controller.
    """
    n = len(runs)
    fig, axes = plt.subplots(n + 1, 1, figsize=(7.5, 2.0 * n + 2.0), sharex=True)
    for ax, run in zip(axes[:-1], runs, strict=False):
        s = _two_cycles(run, first)
        sg = run.signals
        t = sg["t_s"][s]
        ax.plot(t, sg["F1_N"][s] * 1e-3, lw=0.9, label="cylinder 1")
        ax.plot(t, sg["F2_N"][s] * 1e-3, lw=0.9, label="cylinder 2")
        ax.plot(t, sg["F_res_N"][s] * 1e-3, "k", lw=1.1, label="resultant (gripped)")
        ax.plot(t, sg["F_des_N"][s] * 1e-3, "k--", lw=0.8, label="F_des")
        for c in run.cycles:
            if t[0] <= c.t_grip_s <= t[-1]:
                ax.axvspan(c.t_grip_s, c.t_swap_s, color="0.9", zorder=0, lw=0)
        ax.set_ylabel("force [kN]")
        ax.set_title(f"{run.name} (shaded: grip to release)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left", ncol=4)
    av = axes[-1]
    for run in runs:
        s = _two_cycles(run, first)
        av.plot(run.signals["t_s"][s], run.signals["vb_mm_s"][s], lw=0.8, label=run.name)
    av.set_ylabel("billet speed [mm/s]")
    av.set_xlabel("t [s]")
    av.grid(alpha=0.3)
    av.legend(fontsize=7)
    return save_figure(fig, path)


def plot_mill_handover(runs: Sequence[MillRun], path: str | os.PathLike[str], *, cycle: int = 2) -> Path:
    """The resultant force and the valve commands around one handover, every controller overlaid."""
    fig, (af, au) = plt.subplots(2, 1, figsize=(7.5, 4.6), sharex=True)
    for run in runs:
        c = run.cycles[min(cycle, len(run.cycles)) - 1]
        sg = run.signals
        t = sg["t_s"]
        s = slice(int(np.searchsorted(t, c.t_grip_s - 0.3)), int(np.searchsorted(t, c.t_swap_s + 0.6)))
        tt = t[s] - c.t_grip_s
        (line,) = af.plot(tt, sg["F_res_N"][s] * 1e-3, lw=0.9, label=run.name)
        au.plot(tt, sg["u1_cmd_pct"][s], lw=0.8, color=line.get_color())
        au.plot(tt, sg["u2_cmd_pct"][s], lw=0.8, ls="--", color=line.get_color())
    af.set_ylabel("resultant [kN]")
    au.set_ylabel("valve commands [%]\n(solid: 1, dashed: 2)")
    au.set_xlabel(f"t from gripping [s] (cycle {cycle})")
    for a in (af, au):
        a.grid(alpha=0.3)
    af.legend(fontsize=7)
    return save_figure(fig, path)
