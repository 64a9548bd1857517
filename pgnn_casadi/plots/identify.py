"""Figures of an identification: measured vs simulated (Fig. 2 style), residuals, correlations.

Examples
--------
>>> figure_names(("step_p10", "blocked"))
['fit_velocity.png', 'fit_step_p10.png', 'fit_blocked.png', 'correlation.png']
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..identify import FitResult
from ..sim import channel_for

__all__ = ["figure_names", "plot_correlation", "plot_fit_experiment", "plot_fit", "plot_velocity_steps"]

DPI = 90


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def figure_names(experiments: Sequence[str]) -> list[str]:
    """File names :func:`plot_fit` writes for experiments with these names (velocity figure first)."""
    return ["fit_velocity.png"] + [f"fit_{_safe(e)}.png" for e in experiments] + ["correlation.png"]


def plot_velocity_steps(result: FitResult, path: Path) -> Path | None:
    """Fig. 2 of the paper: velocity step responses, measured (solid) and simulated (dashed).

    Returns ``None`` (and writes nothing) when no experiment fits the velocity.
    """
    exps = [e for e in result.experiments if "v_mm_s" in e.channels]
    if not exps:
        return None
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(9.0, 4.0), gridspec_kw={"width_ratios": [3, 2]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    t_steps = []
    for i, e in enumerate(exps):
        k = e.channels.index("v_mm_s")
        c = colors[i % len(colors)]
        t = e.t - e.t[0]
        moved = np.nonzero(e.u != e.u[0])[0]
        t_steps.append(t[moved[0]] if moved.size else 0.0)
        label = f"{e.name} (u = {e.u[-1]:g} %)"
        for a in (ax, zoom):
            a.plot(t, e.measured[k], "-", color=c, lw=1.0, label=label if a is ax else None)
            a.plot(t, e.simulated[k], "--", color="k", lw=0.8)
    t0 = min(t_steps)
    zoom.set_xlim(t0 - 0.01, t0 + 0.15)
    zoom.set_title("first 150 ms after the step", fontsize=9)
    for a in (ax, zoom):
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
    ax.set_ylabel("v [mm/s]")
    ax.set_title("Step responses: measured (solid), identified model (dashed)", fontsize=10)
    ax.legend(fontsize=6, ncol=2, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_fit_experiment(result: FitResult, index: int, path: Path) -> Path:
    """Measured vs simulated for every fitted channel of one experiment, and the residuals."""
    e = result.experiments[index]
    nc = len(e.channels)
    fig, axes = plt.subplots(nc, 2, figsize=(8.0, 1.7 * nc + 0.6), squeeze=False, sharex=True)
    t = e.t - e.t[0]
    for k, c in enumerate(e.channels):
        unit = channel_for(c).unit
        a, b = axes[k]
        a.plot(t, e.measured[k], "-", lw=0.8, label="measured")
        a.plot(t, e.simulated[k], "--", lw=0.9, color="k", label="model")
        a.set_ylabel(f"{c}\n[{unit}]", fontsize=8)
        a.grid(alpha=0.3)
        a.text(0.99, 0.05, f"fit {e.fit_percent[c]:.1f} %", transform=a.transAxes, ha="right", fontsize=7)
        res = e.measured[k] - e.simulated[k]
        sig = e.noise[c][0]
        b.plot(t, res, lw=0.6, color="tab:red")
        b.axhline(2 * sig, color="gray", lw=0.6, ls=":")
        b.axhline(-2 * sig, color="gray", lw=0.6, ls=":")
        b.set_ylabel(f"residual\n[{unit}]", fontsize=8)
        b.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    axes[0, 0].set_title(f"{e.name} ({e.kind.value})", fontsize=9)
    axes[0, 1].set_title("measured - model (dotted: +-2 noise levels)", fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_correlation(result: FitResult, path: Path) -> Path:
    """Correlation matrix of the estimates as a heat map."""
    names = result.names
    k = len(names)
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * k, 0.8 + 0.6 * k))
    C = np.where(np.isfinite(result.correlation), result.correlation, 0.0)
    im = ax.imshow(C, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(k), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(k), names, fontsize=8)
    for i in range(k):
        for j in range(k):
            v = result.correlation[i, j]
            ax.text(j, i, "n/a" if not math.isfinite(v) else f"{v:+.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title("correlation of the estimates", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_fit(result: FitResult, directory: Path) -> list[Path]:
    """Write every identification figure into ``directory``; returns the paths written."""
    directory = Path(directory)
    out = []
    p = plot_velocity_steps(result, directory / "fit_velocity.png")
    if p is not None:
        out.append(p)
    for i, e in enumerate(result.experiments):
        out.append(plot_fit_experiment(result, i, directory / f"fit_{_safe(e.name)}.png"))
    out.append(plot_correlation(result, directory / "correlation.png"))
    return out
