"""Figures of the plant model: trajectories, Fig. 2 (step responses) and Fig. 4 (force tracking)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..sim import Trajectory, channel_for
from ._figure import save_figure

__all__ = ["plot_trajectory", "plot_step_responses", "plot_process_force_tracking"]

_LABELS = {
    "u_pct": "valve opening u [%]",
    "x_mm": "position x [mm]",
    "v_mm_s": "velocity v [mm/s]",
    "pA_bar": "p_A [bar]",
    "pB_bar": "p_B [bar]",
    "F_N": "actuator force F [N]",
    "F_ext_N": "F_ext [N]",
    "F_ref_N": "force set-point [N]",
    "pA2_bar": "p_A2 [bar]",
    "pB2_bar": "p_B2 [bar]",
    "u2_pct": "u_2 [%]",
    "F2_N": "F_2 [N]",
    "v2_mm_s": "v_ref [mm/s]",
    "F_p_N": "pushing force F_p [N]",
}


def plot_trajectory(
    tr: Trajectory,
    path: str | os.PathLike[str],
    *,
    columns: Sequence[str] | None = None,
    title: str = "",
) -> Path:
    """One panel per channel (default: every known channel in the log), time on the x axis."""
    cols = [c for c in (columns or tr.columns) if c in tr]
    groups: list[list[str]] = []
    for c in cols:
        if c in ("pB_bar",) and ["pA_bar"] in groups:
            groups[groups.index(["pA_bar"])].append(c)
        else:
            groups.append([c])
    n = len(groups)
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.6 * n + 0.6), sharex=True, squeeze=False)
    for ax, group in zip(axes[:, 0], groups, strict=True):
        for c in group:
            ax.plot(tr.t, tr[c], lw=1, label=c)
        ax.set_ylabel(_LABELS.get(group[0], group[0]) if len(group) == 1 else "pressure [bar]", fontsize=8)
        if len(group) > 1:
            ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        axes[0, 0].set_title(title, fontsize=9)
    return save_figure(fig, path)


def plot_step_responses(
    responses: Mapping[float, Trajectory],
    path: str | os.PathLike[str],
    *,
    measured: Mapping[float, Trajectory] | None = None,
) -> Path:
    """Fig. 2 analogue: piston velocity for step valve openings (solid: measured if given)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    colors = plt.cm.viridis(np.linspace(0, 0.9, max(len(responses), 1)))
    for color, (u, tr) in zip(colors, sorted(responses.items()), strict=True):
        if measured and u in measured:
            ax.plot(measured[u].t, measured[u]["v_mm_s"], color=color, lw=1.2, label=f"{u:g} % data")
            ax.plot(tr.t, tr["v_mm_s"], "--", color=color, lw=1.2, label=f"{u:g} % model")
        else:
            ax.plot(tr.t, tr["v_mm_s"], color=color, lw=1.2, label=f"u = {u:g} %")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("piston velocity v [mm/s]")
    ax.set_title("Free-cylinder step responses (Fig. 2 analogue, F_ext = 0)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def plot_process_force_tracking(tr: Trajectory, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """Fig. 4 analogue: force set-point, actuator and resistive force, velocity, valve opening."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    ax = axes[0]
    for c, style in (("F_ref_N", "k--"), ("F_N", "C0-"), ("F_p_N", "C2-"), ("F_ext_N", "C1-")):
        if c in tr:
            ax.plot(tr.t, tr[c] / 1e3, style, lw=1.1, label=_LABELS[c].replace("[N]", "[kN]"))
    ax.set_ylabel("force [kN]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    axes[1].plot(tr.t, tr["v_mm_s"], lw=1.1)
    axes[1].set_ylabel(_LABELS["v_mm_s"])
    axes[1].grid(alpha=0.3)
    axes[2].plot(tr.t, tr["u_pct"], lw=1.1)
    axes[2].set_ylabel(_LABELS["u_pct"])
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    axes[0].set_title(title or "Pushing-force set-point tracking against the material (Fig. 4 analogue)", fontsize=9)
    return save_figure(fig, path)


_ = channel_for
