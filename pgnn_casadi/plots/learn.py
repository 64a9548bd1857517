"""Figures of the learning stage: Figs. 11-18 analogues and the benchmark grid beside Table 4."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..learn import BenchmarkTable
from ..sim import Trajectory
from ._figure import save_figure

__all__ = [
    "plot_pgnn_dataset",
    "plot_loss_curves",
    "plot_decomposition",
    "plot_model_comparison",
    "plot_benchmark_vs_table4",
    "plot_lm_vs_adam",
]


def _segments(tr: Trajectory) -> np.ndarray:
    """A time axis that joins the kept strokes without gaps (as the paper's Figs. 12-15)."""
    if "segment" not in tr:
        return tr.t - tr.t[0]
    t = np.empty_like(tr.t)
    offset = 0.0
    seg = tr["segment"]
    for s in np.unique(seg):
        m = seg == s
        ts = tr.t[m] - tr.t[m][0]
        t[m] = ts + offset
        offset = t[m][-1] + (ts[1] - ts[0] if ts.size > 1 else 0.0)
    return t


def plot_pgnn_dataset(tr: Trajectory, A_A: float, A_B: float, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Figs. 12-15: force and p_L*A_bar, the reduced model's force error, valve opening, velocity."""
    out = Path(out_dir)
    t = _segments(tr)
    A_bar = 0.5 * (A_A + A_B)
    pl_abar = (tr.si("pA") - tr.si("pB")) * A_bar
    paths = []
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, tr["F_ref_N"] / 1e3, "k--", lw=1, label="desired force")
    ax.plot(t, tr["F_N"] / 1e3, lw=1, label="actual force F")
    ax.plot(t, pl_abar / 1e3, lw=1, label="p_L A_bar (reduced model, Eq. 22)")
    ax.set(xlabel="t [s] (positive strokes only)", ylabel="force [kN]")
    ax.set_title("PGNN data set: force profile (Fig. 12 analogue)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "fig12_pgnn_data_force.png"))
    err = 100.0 * (pl_abar - tr["F_N"]) / np.maximum(np.abs(tr["F_N"]), 1.0)
    for y, ylabel, title, name in (
        (
            err,
            "(p_L A_bar - F) / F [%]",
            f"Force error of the reduced model (Fig. 13 analogue), mean {np.mean(np.abs(err)):.0f} %",
            "fig13_reduced_model_force_error.png",
        ),
        (tr["u_pct"], "valve opening u [%]", "Valve opening (Fig. 14 analogue)", "fig14_pgnn_data_valve.png"),
        (tr["v_mm_s"], "piston velocity [mm/s]", "Piston speed (Fig. 15 analogue)", "fig15_pgnn_data_velocity.png"),
    ):
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot(t, y, lw=1)
        ax.set(xlabel="t [s] (positive strokes only)", ylabel=ylabel)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        paths.append(save_figure(fig, out / name))
    return paths


def plot_loss_curves(
    histories: Mapping[str, Mapping[str, list[float]]],
    path: str | os.PathLike[str],
    *,
    title: str = "Training and validation loss (Fig. 16 analogue)",
) -> Path:
    """Loss per epoch (scaled target units) of one or more models."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i, (name, h) in enumerate(histories.items()):
        ep = np.arange(1, len(h["train_loss"]) + 1)
        ax.semilogy(ep, h["train_loss"], color=f"C{i}", lw=1.2, label=f"{name} training")
        ax.semilogy(ep, h["val_loss"], "--", color=f"C{i}", lw=1.2, label=f"{name} validation")
    ax.set(xlabel="epoch", ylabel="MSE (scaled target)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def plot_decomposition(
    t: np.ndarray, u: np.ndarray, u_phy: np.ndarray, u_nn: np.ndarray, path: str | os.PathLike[str]
) -> Path:
    """Fig. 17: actual u, physics part, network correction and their sum (validation part)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(t, u, lw=1.2, label="u actual")
    axes[0].plot(t, u_phy + u_nn, "--", lw=1.2, label="u PGNN = u_phy + u_NN")
    axes[0].set_ylabel("u [%]")
    axes[0].legend(fontsize=7)
    axes[1].plot(t, u_phy, color="C1", lw=1.2, label="u_phy (physics layer)")
    axes[1].plot(t, u_nn, color="C2", lw=1.2, label="u_NN (correction)")
    axes[1].set(xlabel="t [s]", ylabel="u [%]")
    axes[1].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("PGNN decomposition on the validation data (Fig. 17 analogue)", fontsize=9)
    return save_figure(fig, path)


def plot_model_comparison(
    t: np.ndarray, u: np.ndarray, predictions: Mapping[str, np.ndarray], path: str | os.PathLike[str]
) -> Path:
    """Fig. 18: actual u against each model's one-step prediction (validation part)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(t, u, "k", lw=1.2, label="u actual")
    for i, (name, pred) in enumerate(predictions.items()):
        axes[0].plot(t, pred, "--", color=f"C{i}", lw=1, label=name)
        mse = np.mean((pred - u) ** 2)
        axes[1].plot(t, pred - u, color=f"C{i}", lw=1, label=f"{name} (MSE {mse:.2e} %^2)")
    axes[0].set_ylabel("u [%]")
    axes[1].set(xlabel="t [s]", ylabel="prediction error [%]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_title("Model comparison on the validation data (Fig. 18 analogue)", fontsize=9)
    return save_figure(fig, path)


def plot_benchmark_vs_table4(ours: BenchmarkTable, paper: BenchmarkTable, path: str | os.PathLike[str]) -> Path:
    """Steady valve opening over speed for each force: our rig (lines), rootfinder (x), Table 4 (o)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    forces = sorted(set(np.round(ours.F, 6)) | set(np.round(paper.F, 6)))
    colors = plt.cm.viridis(np.linspace(0, 0.95, len(forces)))
    for c, F in zip(colors, forces, strict=True):
        m = np.isclose(ours.F, F)
        if m.any():
            ax.plot(ours.v[m] * 1e3, ours.u[m], "-", color=c, lw=1.2, label=f"{F / 1e3:g} kN rig")
            ax.plot(ours.v[m] * 1e3, ours.u_solve[m], "x", color=c, ms=4)
        mp = np.isclose(paper.F, F)
        if mp.any():
            ax.plot(paper.v[mp] * 1e3, paper.u[mp], "o", mfc="none", color=c, ms=5)
    ax.set(xlabel="piston speed [mm/s]", ylabel="steady valve opening [%]")
    ax.set_title("Benchmark data: our rig (lines; x = rootfinder) vs the paper's Table 4 (o)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=3)
    return save_figure(fig, path)


def plot_lm_vs_adam(history: Mapping[str, list[float]], path: str | os.PathLike[str]) -> Path:
    """Fig. 11: benchmark NN validation loss per epoch, Levenberg-Marquardt vs Adam."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(np.arange(1, len(history["train_loss"]) + 1), history["train_loss"], lw=1.2, label="LM training")
    ax.semilogy(np.arange(1, len(history["val_loss"]) + 1), history["val_loss"], "--", lw=1.2, label="LM validation")
    if "adam_val_loss" in history:
        ax.semilogy(
            np.arange(1, len(history["adam_val_loss"]) + 1),
            history["adam_val_loss"],
            lw=1,
            label="Adam validation (same net)",
        )
    ax.set(xlabel="epoch", ylabel="MSE (scaled output)")
    ax.set_title("Benchmark NN training (Fig. 11 analogue)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return save_figure(fig, path)
