"""The mill's entrance cycle in ``pgnn-fit reproduce`` (issue 18): PI alone against PI + each feedforward.

The trained benchmark NN and default PGNN of the realistic rig drive the force mode of both cylinders
of :class:`~pgnn_casadi.plant.MillEntrance` (the built-in ``mill`` preset: the paper's cylinder), ten
cycles over five sensor-noise seeds (a quick run: two cycles, one seed). The ``summary.json`` block
``mill_cycle`` holds, per controller (keys as in ``closed_loop``), the medians over the seeds of each
run's mean over the cycles (``max_*`` and the ripple: the largest over the cycles).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ._stages import _CL_NAMES, Run, StageResult, TrainingStage

__all__ = ["MillStage", "mill_stage"]

#: Noise seeds and cycles of a full run and of a quick one.
MILL_SEEDS, QUICK_MILL_SEEDS = (5, 6, 7, 8, 9), (5,)
MILL_CYCLES, QUICK_MILL_CYCLES = 10, 2


@dataclasses.dataclass(frozen=True)
class MillStage(StageResult):
    """The entrance cycle's scores per controller (``summary`` is the ``mill_cycle`` block)."""


def _verdict(ratios: list[float]) -> str:
    """A feedforward helps when it is below the PI at every seed and by more than 5 % at the median."""
    lo, hi = min(ratios), max(ratios)
    med = float(np.median(ratios))
    if hi < 1.0 and med < 0.95:
        word = "helps (below the PI at every seed)"
    elif lo > 1.0 and med > 1.05:
        word = "hurts (above the PI at every seed)"
    else:
        word = "no clear difference (within 5 % at the median, or mixed over the seeds)"
    return f"{word}: ratio to the PI {med:.2f} [{lo:.2f}, {hi:.2f}]"


def mill_stage(run: Run, training: TrainingStage) -> MillStage:
    """PI, PI + benchmark NN and PI + PGNN on the mill's entrance cycle; figures, table, report section."""
    from ..closed_loop import MILL_MAX_STEP, MillCycle, MillLoops, MillScoring, mill_study, write_mill_table
    from ..plant import load_mill
    from ..plots import plot_mill_cycle, plot_mill_handover
    from ..sim import SimulationSettings, VirtualRig

    mill = load_mill("mill")
    models = training.models
    ffs = {"PI": None, "PI + benchmark NN": models["benchmark_nn"].spec, "PI + PGNN": models["pgnn"].spec}
    seeds, cycles = (QUICK_MILL_SEEDS, QUICK_MILL_CYCLES) if run.quick else (MILL_SEEDS, MILL_CYCLES)
    settings = SimulationSettings(jit=not run.quick, max_step=MILL_MAX_STEP)
    rig = VirtualRig(mill.cylinder)
    study = mill_study(mill, ffs, seeds=seeds, cycles=cycles, rig=rig, settings=settings)
    out_dir = run.art / "mill_cycle"
    out_dir.mkdir(exist_ok=True)
    write_mill_table(study, out_dir)
    first = [r[0] for r in study.runs.values()]
    plot_mill_cycle(first, run.out / "fig07_mill_cycle.png", first=2 if cycles >= 3 else 1)
    plot_mill_handover(first, run.out / "fig07_mill_handover.png", cycle=min(2, cycles))
    s = study.summary()
    key = {n: _CL_NAMES.get(n, n) for n in study.runs}
    summary: dict[str, Any] = {
        "cycles": s["cycles"],
        "seeds": s["seeds"],
        "ise_unit": "kN^2 s per cycle",
        **{
            k: {key[n]: v for n, v in s[k].items()}
            for k in ("ise", "max_force_error_N", "handover_ripple_N", "speed_dip_mm_s", "valve_max_pct", "band_ok")
        },
        "real_time_factor": {key[n]: v for n, v in s["real_time_factor"].items()},
        "settings": s["settings"],
        "table": "artefacts/mill_cycle/mill_cycles.csv",
    }
    cyc, lp, sc = MillCycle(), MillLoops(), MillScoring()
    pi = study.runs["PI"]
    lines = [
        "## The mill's entrance cycle (Sec. 2.3, Fig. 7): two cylinders handing the push over",
        "",
        f"{mill.describe()}; both cylinders with the realistic rig's effects. Resultant push F_des = "
        f"{s['settings']['F_des_N']:g} N; overlap ramps of {cyc.t_overlap:g} s with constant resultant set-point; "
        f"force PI kp {lp.force.kp:g} %/N, ki {lp.force.ki:g} %/(N s) for every variant, the feedforward in force mode "
        f"only; rate limit {lp.du_max:g} % per {lp.Ts * 1e3:g} ms period. {cycles} cycles x {len(seeds)} noise "
        f"seed(s); medians over the seeds of each run's mean over the cycles (max errors and ripple: the largest "
        f"cycle). F_res = the gripped cylinders' actuator forces, what the loops control. Per-cycle table: "
        f"`artefacts/mill_cycle/mill_cycles.csv` (docs/formats/mill-cycle-table.md).",
        "",
        study.markdown(),
        "",
    ]
    for name in ffs:
        if name == "PI":
            continue
        rows = study.runs[name]
        push = [r.mean()["ise_push_kN2s"] / p.mean()["ise_push_kN2s"] for r, p in zip(rows, pi, strict=True)]
        ho = [r.mean()["ise_handover_kN2s"] / p.mean()["ise_handover_kN2s"] for r, p in zip(rows, pi, strict=True)]
        lines.append(f"- {name}: steady push ISE {_verdict(push)}; handover ISE {_verdict(ho)}.")
    jump = max(c.switch_jump_unlimited_pct for r in pi for c in r.cycles)
    err = max(c.max_error_handover_N for r in pi for c in r.cycles)
    lines += [
        f"- Bumpless transfer (PI alone): the largest valve-command step at a mode switch was {jump:.2f} % "
        f"(rate limit {lp.du_max:g} %); the resultant stayed within {err:.0f} N of F_des through every handover "
        f"(band {sc.band:g} N: {'kept' if all(s['band_ok'].values()) else 'NOT kept'} by every controller). The "
        "largest error at handover is the step at gripping: the incoming cylinder's own friction force joins the "
        "resultant until the leader's loop sheds it.",
        "- Real-time factor (simulated / wall-clock time, graph build excluded, median over seeds): "
        + ", ".join(f"{n} {v:.0f}x" for n, v in s["real_time_factor"].items())
        + ("" if not run.quick else " (quick run: no JIT)")
        + ".",
        "",
        "![Fig. 7 analogue](fig07_mill_cycle.png)",
        "",
        "![handover](fig07_mill_handover.png)",
        "",
    ]
    return MillStage(summary=summary, report=tuple(lines))
