"""Figures: every plot of the toolkit, one public module per stage. matplotlib is imported only here.

Every function takes finished values (trajectories, fit results, ...) and a target path, writes one
small PNG and returns the path; none of them computes anything the stages do not already hand over.
Modules: :mod:`~pgnn_casadi.plots.model`, :mod:`~pgnn_casadi.plots.identify`,
:mod:`~pgnn_casadi.plots.reduce`, :mod:`~pgnn_casadi.plots.learn`, :mod:`~pgnn_casadi.plots.closed_loop`,
:mod:`~pgnn_casadi.plots.mill`.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless: figures go to files

from .closed_loop import (
    plot_experiment,
    plot_force_tracking,
    plot_monte_carlo,
    plot_ood,
    plot_ratio_summary,
    plot_valve_opening,
    plot_velocities,
)
from .identify import figure_names, plot_correlation, plot_fit, plot_fit_experiment, plot_velocity_steps
from .learn import (
    plot_benchmark_vs_table4,
    plot_decomposition,
    plot_lm_vs_adam,
    plot_loss_curves,
    plot_model_comparison,
    plot_pgnn_dataset,
)
from .mill import plot_mill_cycle, plot_mill_handover
from .model import plot_process_force_tracking, plot_step_responses, plot_trajectory
from .reduce import FIG5_NAME, PAPER_FORCE_ERRORS, Fig5Result, fig5_analogue, plot_step_comparison

__all__ = [
    "plot_mill_cycle",
    "plot_mill_handover",
    "FIG5_NAME",
    "PAPER_FORCE_ERRORS",
    "Fig5Result",
    "fig5_analogue",
    "figure_names",
    "plot_benchmark_vs_table4",
    "plot_correlation",
    "plot_decomposition",
    "plot_experiment",
    "plot_fit",
    "plot_fit_experiment",
    "plot_process_force_tracking",
    "plot_force_tracking",
    "plot_lm_vs_adam",
    "plot_loss_curves",
    "plot_model_comparison",
    "plot_monte_carlo",
    "plot_ood",
    "plot_ratio_summary",
    "plot_pgnn_dataset",
    "plot_step_comparison",
    "plot_step_responses",
    "plot_trajectory",
    "plot_valve_opening",
    "plot_velocities",
    "plot_velocity_steps",
]
