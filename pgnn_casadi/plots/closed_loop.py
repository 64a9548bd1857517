"""Figures of the closed-loop stage: Figs. 19-23 analogues, the OOD study and the Monte-Carlo box plot.

Every function takes finished result values of :mod:`pgnn_casadi.closed_loop` and a path, writes
one small PNG and returns the path.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..closed_loop import ControllerRun, ExperimentResult, MonteCarloResult, OodResult, ratio_summary, run_slugs
from ._figure import save_figure

__all__ = [
    "plot_force_tracking",
    "plot_valve_opening",
    "plot_velocities",
    "plot_ood",
    "plot_ratio_summary",
    "plot_monte_carlo",
    "plot_experiment",
]


def _window(ax: plt.Axes, run: ControllerRun) -> None:
    ax.axvspan(*run.window, color="0.92", zorder=0, lw=0)


def plot_force_tracking(result: ExperimentResult, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """Fig. 20 / Fig. 22 analogue: set-point and force of every controller, and the error."""
    fig, (ax, ae) = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    first = result.runs[0]
    tr0 = first.trajectory
    _window(ax, first)
    _window(ae, first)
    ax.plot(tr0.t, tr0["F_ref_N"] * 1e-3, "k--", lw=1.2, label="set-point")
    peak = 0.0
    for run in result.runs:
        tr = run.trajectory
        err = (tr["F_ref_N"] - tr["F_true_N"]) * 1e-3
        ax.plot(tr.t, tr["F_true_N"] * 1e-3, lw=0.9, label=f"{run.name} (ISE {run.ise:.3g})")
        ae.plot(tr.t, err, lw=0.8)
        inside = (tr.t >= run.window[0]) & (tr.t < run.window[1])
        peak = max(peak, float(np.max(np.abs(err[inside]))) if inside.any() else 0.0)
    if peak > 0:
        ae.set_ylim(-1.2 * peak, 1.2 * peak)  # scaled to the ISE window (the start-up is larger)
    ax.set_ylabel("force F [kN]")
    ae.set_ylabel("F_ref - F [kN]")
    ae.set_xlabel("t [s] (shaded: ISE window; ISE in kN^2 s)")
    ax.legend(fontsize=7, loc="best")
    for a in (ax, ae):
        a.grid(alpha=0.3)
    ax.set_title(title or f"force tracking, experiment {result.experiment.get('section', '')}", fontsize=9)
    return save_figure(fig, path)


def plot_velocities(result: ExperimentResult, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """Fig. 19 / Fig. 23 analogue: cylinder 2's set-point and the piston speed per controller."""
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    first = result.runs[0]
    _window(ax, first)
    ax.plot(first.trajectory.t, first.trajectory["v2_mm_s"], "k--", lw=1.2, label="set-point (cylinder 2)")
    for run in result.runs:
        ax.plot(run.trajectory.t, run.trajectory["v_mm_s"], lw=0.8, label=run.name)
    ax.set_ylabel("piston speed v [mm/s]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or f"piston speeds, experiment {result.experiment.get('section', '')}", fontsize=9)
    return save_figure(fig, path)


def plot_valve_opening(run: ControllerRun, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """Fig. 21 analogue: total valve command ``u``, its feedforward part ``u_ff`` (and, for the
    PGNN, the physics part ``u_phy`` and the correction ``u_nn``), with the piston speed."""
    tr = run.trajectory
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    _window(ax, run)
    ax.plot(tr.t, tr["u_pct"], lw=0.8, label="u (total)")
    ax.plot(tr.t, tr["u_ff_pct"], lw=1.0, label="u_ff (feedforward)")
    if run.feedforward == "pgnn":
        ax.plot(tr.t, tr["u_phy_pct"], lw=0.8, label="u_phy")
        ax.plot(tr.t, tr["u_nn_pct"], lw=0.8, label="u_nn")
    ax.set_ylabel("valve opening [%]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(tr.t, tr["v_mm_s"], color="0.5", lw=0.6, label="v")
    ax2.set_ylabel("v [mm/s]", color="0.4")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title or f"valve opening, {run.name}", fontsize=9)
    return save_figure(fig, path)


def plot_experiment(result: ExperimentResult, out: str | os.PathLike[str], *, prefix: str) -> tuple[Path, ...]:
    """Force, speed and (for every run with a feedforward) valve-opening figures into ``out``."""
    out = Path(out)
    paths = [
        plot_force_tracking(result, out / f"{prefix}_force.png"),
        plot_velocities(result, out / f"{prefix}_speed.png"),
    ]
    slugs = run_slugs(result)
    for run in result.runs:
        if run.feedforward != "none":
            slug = slugs[run.name].removeprefix("pi_")
            paths.append(plot_valve_opening(run, out / f"{prefix}_valve_{slug}.png"))
    return tuple(paths)


def plot_ood(result: OodResult, path: str | os.PathLike[str]) -> Path:
    """OOD study: per condition, each controller's ISE ratio to the PI over the ramp draws.

    Bars are the median ratio, whiskers the 5-95 % range over the draws (log scale; the PI is 1).
    """
    groups = {}
    for i, c in enumerate(result.conditions):
        label = c.label + ("\n(training)" if c.in_distribution else "")
        groups[label] = ratio_summary(result.samples[i], result.controllers, "PI")
    title = (
        f"ISE ratio to the PI outside the training data, median and 5-95 % over {len(result.seeds)} ramp draws "
        "(recurrent models trained at 40 mm/s, 1-5 kN)"
    )
    return plot_ratio_summary(groups, path, title=title)


def plot_ratio_summary(
    groups: Mapping[str, Mapping[str, Mapping[str, float]]],
    path: str | os.PathLike[str],
    *,
    title: str,
    reference: str = "PI",
) -> Path:
    """Grouped bars of the median ISE ratio to the reference with 5-95 % whiskers.

    ``groups`` maps a group label (an experiment, a condition) to a :func:`ratio_summary`-style
    ``{controller: {"median", "p05", "p95", ...}}``; the reference controller is left out.
    """
    names = [c for c in next(iter(groups.values())) if c != reference]
    n_g, n_k = len(groups), max(len(names), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * n_g + 3.0), 3.6))
    width = 0.8 / n_k
    x = np.arange(n_g)
    for j, name in enumerate(names):
        med = np.array([g[name]["median"] for g in groups.values()])
        lo = np.array([g[name]["p05"] for g in groups.values()])
        hi = np.array([g[name]["p95"] for g in groups.values()])
        pos = x + (j - (n_k - 1) / 2) * width
        ax.bar(pos, med, width, label=name)
        ax.errorbar(pos, med, yerr=[med - lo, hi - med], fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, list(groups), fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel(f"ISE / ISE of the {reference}")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=min(n_k, 3))
    ax.set_title(title, fontsize=8)
    return save_figure(fig, path)


def plot_monte_carlo(result: MonteCarloResult, path: str | os.PathLike[str]) -> Path:
    """Monte-Carlo robustness: box plot of each controller's ISE ratio to the PI over the perturbed plants.

    Member ``i`` is the same plant for every controller, so the ratio is taken member by member;
    boxes are the quartiles, whiskers the 5-95 % range; stars the nominal rig.
    """
    j_pi = result.controllers.index("PI")
    names = [c for c in result.controllers if c != "PI"]
    fig, ax = plt.subplots(figsize=(7.0, 3.4))
    data = []
    for name in names:
        r = result.ise[:, result.controllers.index(name)] / result.ise[:, j_pi]
        data.append(r[np.isfinite(r)])
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(np.arange(1, len(data) + 1), names, fontsize=7)
    for j, name in enumerate(names):
        nominal = result.nominal_ise[name] / result.nominal_ise["PI"]
        ax.plot(j + 1, nominal, "k*", ms=7, label="nominal rig" if j == 0 else None)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_ylabel("ISE / ISE of the PI")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    ax.set_title(f"ISE ratio to the PI over {result.ise.shape[0]} perturbed plants (whiskers 5-95 %)", fontsize=8)
    return save_figure(fig, path)
