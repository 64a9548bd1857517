"""Figures of the reduction stage: the Fig. 5 analogue (full vs reduced step responses).

:func:`plot_step_comparison` draws finished :class:`~pgnn_casadi.reduce.StepComparison` values;
:func:`fig5_analogue` is the one-call entry point for the ``reproduce`` pipeline: it computes the
three cases below, writes one PNG into a directory and returns the force errors.

Cases (rows of the figure):

1. ``assumptions`` -- :class:`~pgnn_casadi.plant.Process` with ``F_yield = 0``: the material
   flows at once, so Eqs. 23 and 25 of the reduction hold exactly and the remaining error is the
   one the paper blames (Eqs. 14/16/22 with unequal areas, flow linearisation, leakage, Stribeck).
   Its three errors are the headline numbers.
2. ``paper_material`` -- the paper's material (``F_yield`` of the set, 4000 N, ``tau_ext`` 2 ms)
   against Eq. 35 as printed: Eq. 25 drops the integration constant ``-tau_ext/m F_yield``.
3. ``paper_material_yield_offset`` -- the same material against the reduction with that constant
   kept (:attr:`~pgnn_casadi.reduce.VelocityRelation.YIELD_OFFSET`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt

from ..plant import ParameterSet
from ..reduce import OperatingPoint, StepComparison, VelocityRelation, compare_step_responses
from ._figure import save_figure

__all__ = ["FIG5_NAME", "PAPER_FORCE_ERRORS", "Fig5Result", "fig5_analogue", "plot_step_comparison"]

#: File name written by :func:`fig5_analogue`.
FIG5_NAME = "fig5_reduced_vs_full.png"

#: Force errors of the reduced model the paper reports (small, nominal, large opening), %.
PAPER_FORCE_ERRORS: tuple[float, float, float] = (45.0, 33.0, 20.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Fig5Result:
    """What :func:`fig5_analogue` produced.

    Attributes
    ----------
    path
        The PNG written.
    openings
        Step openings (%).
    force_error_pct
        Signed steady-state force errors of the ``assumptions`` case, one per opening (%).
    errors
        Case name -> signed steady-state force errors (%), for all three cases.
    paper_error_pct
        The paper's 45 / 33 / 20 %.
    comparisons
        Case name -> :class:`~pgnn_casadi.reduce.StepComparison`.
    """

    path: Path
    openings: tuple[float, ...]
    force_error_pct: tuple[float, ...]
    errors: dict[str, tuple[float, ...]]
    paper_error_pct: tuple[float, float, float]
    comparisons: dict[str, StepComparison]


def plot_step_comparison(rows: Sequence[tuple[str, Sequence[StepComparison]]], path: str | os.PathLike[str]) -> Path:
    """Draw pushing-force step responses, full vs reduced: one row per entry, one column per opening.

    Parameters
    ----------
    rows
        ``(title, comparisons)`` per row; every comparison of a row must share the openings. The
        full model is drawn from the first comparison of the row, each comparison adds a dashed
        reduced-model curve.
    path
        Target PNG (written atomically).
    """
    rows = list(rows)
    ncol = max(len(r[1][0].openings) for r in rows)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(3.4 * ncol, 2.7 * len(rows)), squeeze=False, sharex=True)
    styles = ("--", ":")
    for i, (title, comps) in enumerate(rows):
        first = comps[0]
        for j, u in enumerate(first.openings):
            ax = axes[i][j]
            t_ms = first.t * 1e3
            ax.plot(t_ms, first.F_full[j] / 1e3, "k-", lw=1.4, label="full model $F_p$")
            label_err = []
            for c, ls in zip(comps, styles, strict=False):
                lab = (
                    "Eq. 35, Eq. 25 as printed"
                    if c.velocity_relation is VelocityRelation.PAPER
                    else "Eq. 35, yield offset kept"
                )
                ax.plot(t_ms, c.F_reduced[j] / 1e3, ls, lw=1.4, label=f"{lab} $F_{{p,lin}}$")
                label_err.append(f"{c.force_error_pct[j]:+.1f} %")
            ax.set_title(f"u = {u:g} %: error {', '.join(label_err)}", fontsize=9)
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{title}\nforce (kN)", fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel("time (ms)")
            if j == 0:
                ax.legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 5 analogue: pushing force, full nonlinear model vs reduced Eq. 35", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100, tight=False)


def fig5_analogue(
    params: ParameterSet,
    out_dir: str | os.PathLike[str],
    *,
    openings: Sequence[float] = (7.0, 14.0, 28.0),
    operating_point: OperatingPoint | None = None,
    duration: float = 0.1,
    name: str = FIG5_NAME,
) -> Fig5Result:
    """Compute the three cases of the module docstring, write ``out_dir/name``, return the errors.

    Examples
    --------
    >>> import tempfile
    >>> from pgnn_casadi.plant import paper_parameters
    >>> with tempfile.TemporaryDirectory() as d:  # doctest: +SKIP
    ...     r = fig5_analogue(paper_parameters(), d)
    """
    common = {"openings": openings, "operating_point": operating_point, "duration": duration}
    cases = {
        "assumptions": compare_step_responses(params, F_yield=0.0, **common),
        "paper_material": compare_step_responses(params, F_yield=None, **common),
        "paper_material_yield_offset": compare_step_responses(
            params, F_yield=None, velocity_relation=VelocityRelation.YIELD_OFFSET, **common
        ),
    }
    Fy = params.F_yield
    rows = [
        ("F_yield = 0 (Eqs. 23, 25 exact)", [cases["assumptions"]]),
        (f"F_yield = {Fy:g} N", [cases["paper_material"], cases["paper_material_yield_offset"]]),
    ]
    path = plot_step_comparison(rows, Path(out_dir) / name)
    errors = {k: tuple(float(e) for e in c.force_error_pct) for k, c in cases.items()}
    return Fig5Result(
        path=path,
        openings=tuple(float(u) for u in openings),
        force_error_pct=errors["assumptions"],
        errors=errors,
        paper_error_pct=PAPER_FORCE_ERRORS,
        comparisons=cases,
    )
